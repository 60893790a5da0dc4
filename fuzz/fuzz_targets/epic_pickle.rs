//! A 100DOH detections pickle from arbitrary bytes: an error, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = vrb_epic::detections::parse_pickle(std::path::Path::new("fuzz.pkl"), data);
});
