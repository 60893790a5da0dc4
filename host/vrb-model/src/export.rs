//! f32 weights as SafeTensors: named tensors (`encoder.stem.conv.weight`, ...)
//! with the network's configuration in the file's metadata, so a file alone
//! is enough to rebuild the network it came from.

use std::path::Path;

use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::Device;

use crate::TrainError;
use crate::config::NetConfig;
use crate::net::AffordanceNet;

/// Metadata key holding the [`NetConfig`] as JSON.
pub const CONFIG_KEY: &str = "vrb.net_config";
/// Metadata key holding the export format version.
pub const VERSION_KEY: &str = "vrb.format";
/// The export format version this build writes and reads.
pub const FORMAT_VERSION: &str = "1";

/// The network's weights and configuration as SafeTensors bytes.
pub fn to_safetensors(net: &AffordanceNet, cfg: &NetConfig) -> Result<Vec<u8>, TrainError> {
    let json = serde_json::to_string(cfg).map_err(|e| TrainError::Checkpoint(e.to_string()))?;
    let mut store = SafetensorsStore::from_bytes(None)
        .metadata(CONFIG_KEY, json)
        .metadata(VERSION_KEY, FORMAT_VERSION);
    net.save_into(&mut store)
        .map_err(|e| TrainError::Checkpoint(format!("safetensors export: {e}")))?;
    store
        .get_bytes()
        .map_err(|e| TrainError::Checkpoint(format!("safetensors export: {e}")))
}

/// Reads the configuration a SafeTensors file was exported with.
pub fn config_of(path: &Path, bytes: &[u8]) -> Result<NetConfig, TrainError> {
    let bad = |what: String| TrainError::Checkpoint(format!("{}: {what}", path.display()));
    let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| bad(format!("not a SafeTensors file ({e})")))?;
    let map = meta
        .metadata()
        .as_ref()
        .ok_or_else(|| bad("no metadata: not exported by `vrb-host export`".into()))?;
    match map.get(VERSION_KEY).map(String::as_str) {
        Some(FORMAT_VERSION) => {}
        Some(v) => {
            return Err(bad(format!(
                "export format `{v}`, this build reads `{FORMAT_VERSION}`"
            )));
        }
        None => return Err(bad(format!("no `{VERSION_KEY}` in the metadata"))),
    }
    let json = map
        .get(CONFIG_KEY)
        .ok_or_else(|| bad(format!("no `{CONFIG_KEY}` in the metadata")))?;
    serde_json::from_str(json).map_err(|e| bad(format!("`{CONFIG_KEY}`: {e}")))
}

/// Loads an exported network; every tensor must be present with its shape.
pub fn load_safetensors(
    path: &Path,
    device: &Device,
) -> Result<(AffordanceNet, NetConfig), TrainError> {
    let bytes = std::fs::read(path).map_err(|e| TrainError::io(path, e))?;
    let cfg = config_of(path, &bytes)?;
    let mut net = AffordanceNet::new(&cfg, device);
    let mut store = SafetensorsStore::from_bytes(Some(bytes)).allow_partial(false);
    let result = net
        .load_from(&mut store)
        .map_err(|e| TrainError::Checkpoint(format!("{}: {e}", path.display())))?;
    if !result.errors.is_empty() || !result.missing.is_empty() {
        return Err(TrainError::Checkpoint(format!(
            "{}: tensors missing {:?}, errors {:?}",
            path.display(),
            result.missing,
            result.errors
        )));
    }
    Ok((net, cfg))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::net::image_tensor;
    use crate::quantize::values;

    #[test]
    fn export_round_trips_and_names_tensors() {
        let device = Device::flex();
        let cfg = NetConfig::tiny();
        let net = AffordanceNet::new(&cfg, &device);
        let bytes = to_safetensors(&net, &cfg).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let names = st.names();
        assert!(names.contains(&"encoder.stem.conv.weight"), "{names:?}");
        let dir = std::env::temp_dir().join(format!("vrb-export-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("m.safetensors");
        std::fs::write(&path, &bytes).unwrap();
        let (back, cfg2) = load_safetensors(&path, &device).unwrap();
        assert_eq!(cfg2, cfg);
        let img = crate::bench::demo_image(cfg.crop, 3);
        let a = values(
            net.forward(image_tensor(&img, cfg.crop, cfg.crop, &device))
                .contacts,
        );
        let b = values(
            back.forward(image_tensor(&img, cfg.crop, cfg.crop, &device))
                .contacts,
        );
        assert_eq!(a, b);
        // A file of another kind is refused with its name.
        std::fs::write(&path, b"not safetensors").unwrap();
        let e = load_safetensors(&path, &device).unwrap_err().to_string();
        assert!(e.contains("m.safetensors"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
