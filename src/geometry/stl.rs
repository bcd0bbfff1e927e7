//! STL reading (binary and ASCII) and writing.
