//! What users exchange with sideslip: wire types, key expressions, codecs and
//! the log file formats of SPEC.md §7. No Zenoh, no mathematics.
