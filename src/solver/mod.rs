//! Time integrators and the quasi-static solver behind one interface.
