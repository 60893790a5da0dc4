//! candump log lines: any text parses or is refused without a panic, and
//! a line that parses formats back to a line that parses to the same entry
//! (the time to candump's microsecond).
#![no_main]

use libfuzzer_sys::fuzz_target;
use vrb_can::candump::{format_entry, parse_line};

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    for line in text.lines() {
        if let Ok(e) = parse_line(line) {
            let again = parse_line(&format_entry(&e)).expect("a formatted entry parses");
            assert_eq!((&again.iface, &again.frame), (&e.iface, &e.frame));
            assert!((again.t - e.t).abs() <= 5e-7 + 1e-15 * e.t.abs(), "{} vs {}", again.t, e.t);
        }
    }
});
