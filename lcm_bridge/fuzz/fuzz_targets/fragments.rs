//! libFuzzer target: `lcm_bridge::fuzzing::fragments` must not panic on any input.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    lcm_bridge::fuzzing::fragments(data);
});
