"""Sub-commands of the egm-dmp command line, one module each."""
