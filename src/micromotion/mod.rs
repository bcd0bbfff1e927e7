//! Micromotion of cementless femoral components (MODEL_SPEC 5, issue 7
//! item 3): the fixation design (bone cuts, pegs, bone substitute), the
//! compliant bone-implant interface, and the per-plane micromotion of a
//! trial, actual and as three displacement sensors would report it.
//!
//! Coupling (a documented choice, docs/micromotion.md): one way. The rig
//! solves the knee with the component rigidly on the femur; the articular
//! loads on the component then displace it on the interface. Micromotion is
//! tens of micrometres, three orders below the articular kinematics, so it
//! does not change the loads that cause it.

pub mod design;
pub mod interface;
pub mod report;
pub mod trial;

pub use design::{list_designs, resolve_design, Bone, BonePreset, FixationDesign};
pub use interface::Interface;
pub use trial::{analyse, FrameLoad, Trial};
