//! Ground truth for sideslip: a vehicle simulator richer than the filter's
//! model, standard manoeuvres and sensor noise models (SPEC.md §5).
