//! The C header declares exactly the functions the C-ABI library defines
//! (struct layouts are checked at run time by capi/tests/control_step.c).

use std::collections::BTreeSet;

fn root() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Identifiers starting with `vrb_` that are directly followed by `(`.
fn called_names(text: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let b = text.as_bytes();
    let mut i = 0;
    while let Some(p) = text[i..].find("vrb_") {
        let s = i + p;
        let mut e = s;
        while e < b.len() && (b[e].is_ascii_alphanumeric() || b[e] == b'_') {
            e += 1;
        }
        let boundary = s == 0 || !(b[s - 1].is_ascii_alphanumeric() || b[s - 1] == b'_');
        if boundary && b.get(e) == Some(&b'(') {
            out.insert(text[s..e].to_string());
        }
        i = e.max(s + 1);
    }
    out
}

#[test]
fn header_and_library_agree_on_the_functions() {
    let header =
        std::fs::read_to_string(root().join("firmware-shim/capi/include/vrb_firmware.h")).unwrap();
    let lib = std::fs::read_to_string(root().join("firmware-shim/capi/src/lib.rs")).unwrap();
    let declared = called_names(&header);
    // Exported functions: `extern "C" fn vrb_...(`.
    let defined: BTreeSet<String> = lib
        .split("extern \"C\" fn ")
        .skip(1)
        .filter_map(|rest| rest.split('(').next())
        .map(str::to_string)
        .collect();
    assert!(defined.len() >= 10, "{defined:?}");
    assert_eq!(declared, defined, "header vs library");
    // One version number on both sides.
    let version = lib
        .split("VRB_ABI_VERSION: u32 = ")
        .nth(1)
        .and_then(|r| r.split(';').next())
        .expect("the library defines VRB_ABI_VERSION");
    assert!(
        header.contains(&format!("#define VRB_ABI_VERSION {version}u")),
        "the header's VRB_ABI_VERSION is not the library's {version}"
    );
}
