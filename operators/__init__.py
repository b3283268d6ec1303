"""One module per user action (Import PROX scene, Import RGB-D frame, Fit Body, ...)."""
