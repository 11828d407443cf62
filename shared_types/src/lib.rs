//! shared_types
