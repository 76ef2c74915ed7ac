"""The EGM daemon: the 250 Hz loop over its transports, real-time policy and reporting."""
