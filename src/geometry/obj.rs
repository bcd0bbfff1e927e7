//! Wavefront OBJ reading.
