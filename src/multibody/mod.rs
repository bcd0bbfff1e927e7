//! Multibody dynamics in reduced coordinates (tree of rigid bodies and joints).
