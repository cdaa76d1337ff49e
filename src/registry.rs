//! The loop-kind registry: every kind a loop set may name, with its ports and builder.
//! Kinds come from the crates that define them; adding one never touches the runtime.

use flightloop_runtime::config::KindInfo;
use flightloop_runtime::node::Builder;

/// All registered loop kinds.
pub fn kinds() -> Vec<(KindInfo, Builder)> {
    // The flight-stack laws register here as they land.
    let mut k = flightloop_runtime::synthetic::kinds();
    k.extend(flightloop_plant::node::kinds());
    k.extend(crate::stack::kinds());
    k.extend(crate::stack_fw::kinds());
    k.extend(crate::record::kinds());
    k
}

/// The port declarations of every kind (what config validation needs).
pub fn infos() -> Vec<KindInfo> {
    kinds().into_iter().map(|(k, _)| k).collect()
}

/// The kind named `name`.
pub fn find(name: &str) -> Option<(KindInfo, Builder)> {
    kinds().into_iter().find(|(k, _)| k.name == name)
}
