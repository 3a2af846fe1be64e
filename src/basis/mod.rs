//! The classical bases the neural basis functions are measured against.

pub mod haar;
pub mod sg;
pub mod sh;
