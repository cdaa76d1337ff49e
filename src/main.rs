//! flightloop: hard-rate flight-control loop sets on Linux, one pinned process per loop over
//! iceoryx2 shared memory, with timing evidence.

/// Small blocks from a lock-free pool during releases, every other allocation counted (see
/// `flightloop_runtime::alloc`).
#[global_allocator]
static ALLOC: flightloop_runtime::alloc::RtAllocator = flightloop_runtime::alloc::RtAllocator;

fn main() {
    flightloop::cli::main(flightloop::registry::Registry::builtin())
}
