//! flightloop's command line in a binary that forgot `RtAllocator`: it works, and says at
//! start that allocations in releases are not counted (a test checks the warning).

fn main() {
    flightloop::cli::main(flightloop::registry::Registry::builtin())
}
