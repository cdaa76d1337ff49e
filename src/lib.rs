//! flightloop as a library: the loop-kind registry, the flight stack's kinds, the command
//! implementations and the design checks, so the binary, the fuzz targets and a user's own
//! tools share them.

pub mod checks;
pub mod design_cli;
pub mod fuzz_targets;
pub mod inject;
pub mod plant_cli;
pub mod plots;
pub mod probe;
pub mod record;
pub mod registry;
pub mod stack;
pub mod stack_fw;
