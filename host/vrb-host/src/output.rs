//! What every command shares for its output: the report, printed as text
//! or as one JSON object, and files written whole or not at all.

use anyhow::Context;

/// Print `report` as one JSON object (`json`) or as its text.
pub(crate) fn emit<T: serde::Serialize + std::fmt::Display>(
    report: &T,
    json: bool,
) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string(report)?);
    } else {
        print!("{report}");
    }
    Ok(())
}

/// Write `bytes` to `path` through a temporary file in the same folder and a rename.
pub(crate) fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> anyhow::Result<()> {
    vrb_durable::write_atomic(path, bytes).with_context(|| format!("writing {}", path.display()))
}
