//! Implant model: femoral component, tibial insert and optional patellar
//! button (parametric or from meshes), and the spring layer on the insert.
