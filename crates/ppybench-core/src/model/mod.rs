//! Physics of the trilayer PPy actuator (paper Sections II–III). Pure: numbers in, numbers out.

pub mod full;
pub mod inversion;
pub mod network;
pub mod params;
pub mod reduced;
pub mod report;

pub use full::full_tf;
pub use params::{Actuator, ActuatorConfig, Geometry};
pub use reduced::{theta_out_of_range, SecondOrder, ThirdOrder, THETA_RANGES};
