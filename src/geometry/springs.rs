//! Spring layer.
