//! The vehicle model and the filters.
