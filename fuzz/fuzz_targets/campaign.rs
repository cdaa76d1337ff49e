#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| flightloop::fuzz_targets::campaign(data));
