"""The four devices: one pure incremental codec per protocol and one thin driver per transport."""
