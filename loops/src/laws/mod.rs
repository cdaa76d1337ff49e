//! Control laws (chapter 1.3.3, 1.4): pure structs with `step()`, no I/O, no allocation,
//! fixed-size glam types. The nodes that wire them to topics live with the loop kinds.

pub mod airplane;
pub mod attitude;
pub mod estimator;
pub mod l1;
pub mod path;
pub mod position;
pub mod servo;
pub mod throttle;
pub mod velocity;
