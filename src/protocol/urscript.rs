//! URScript: the subset cellguard sends and the simulator interprets (parsing and program generation).
