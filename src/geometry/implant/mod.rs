//! Parametric implant generators (femoral component, tibial inserts, patellar buttons).
