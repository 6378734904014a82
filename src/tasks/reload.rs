//! Config reload task: SIGHUP and file changes in the config's parent directory, validate, then hand over.
