//! The Rust client of the sideslip service. It depends on `sideslip-proto`
//! alone, so that an edge gateway builds it without the estimator.
