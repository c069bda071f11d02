//! End-to-end tests across the sideslip crates live in `tests/tests/`.
