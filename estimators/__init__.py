"""slacbench estimators: the shared system model, the estimator interface and the estimators."""
