//! f32 weights as SafeTensors: named tensors (`encoder.stem.conv.weight`, ...)
//! with the network's configuration in the file's metadata, so a file alone
//! is enough to rebuild the network it came from.

use std::path::Path;

use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::Device;

use crate::TrainError;
use crate::config::NetConfig;
use crate::net::AffordanceNet;
use crate::official::{OfficialConfig, OfficialNet};

/// Metadata key holding the [`NetConfig`] as JSON.
pub const CONFIG_KEY: &str = "vrb.net_config";
/// Metadata key holding the export format version.
pub const VERSION_KEY: &str = "vrb.format";
/// The export format version this build writes and reads.
pub const FORMAT_VERSION: &str = "1";
/// Metadata key naming the network: `affordance` (ours; the default when
/// absent) or `official` (the released VRB network, its
/// [`OfficialConfig`] under [`CONFIG_KEY`]).
pub const NET_KEY: &str = "vrb.net";

/// A network read back from an export.
pub enum Exported {
    /// Ours, with its configuration.
    Affordance(Box<AffordanceNet>, NetConfig),
    /// The released VRB network, with its sizes.
    Official(Box<OfficialNet>, OfficialConfig),
}

/// The released network's weights and sizes as SafeTensors bytes.
pub fn official_to_safetensors(
    net: &OfficialNet,
    cfg: &OfficialConfig,
) -> Result<Vec<u8>, TrainError> {
    let json = serde_json::to_string(cfg).map_err(|e| TrainError::Checkpoint(e.to_string()))?;
    let mut store = SafetensorsStore::from_bytes(None)
        .metadata(CONFIG_KEY, json)
        .metadata(VERSION_KEY, FORMAT_VERSION)
        .metadata(NET_KEY, "official");
    net.save_into(&mut store)
        .map_err(|e| TrainError::Checkpoint(format!("safetensors export: {e}")))?;
    store
        .get_bytes()
        .map_err(|e| TrainError::Checkpoint(format!("safetensors export: {e}")))
}

/// Loads an export of either network; every tensor must be present with its shape.
pub fn load_exported(path: &Path, device: &Device) -> Result<Exported, TrainError> {
    let bytes = std::fs::read(path).map_err(|e| TrainError::io(path, e))?;
    let meta = metadata(path, &bytes)?;
    let bad = |what: String| TrainError::Checkpoint(format!("{}: {what}", path.display()));
    let json = meta
        .get(CONFIG_KEY)
        .ok_or_else(|| bad(format!("no `{CONFIG_KEY}` in the metadata")))?;
    match meta.get(NET_KEY).map(String::as_str) {
        None | Some("affordance") => {
            let cfg: NetConfig =
                serde_json::from_str(json).map_err(|e| bad(format!("`{CONFIG_KEY}`: {e}")))?;
            let mut net = AffordanceNet::new(&cfg, device);
            apply(path, &mut net, bytes)?;
            Ok(Exported::Affordance(Box::new(net), cfg))
        }
        Some("official") => {
            let cfg: OfficialConfig =
                serde_json::from_str(json).map_err(|e| bad(format!("`{CONFIG_KEY}`: {e}")))?;
            let mut net = OfficialNet::new(&cfg, device);
            apply(path, &mut net, bytes)?;
            Ok(Exported::Official(Box::new(net), cfg))
        }
        Some(other) => Err(bad(format!(
            "`{NET_KEY}` is `{other}`: expected affordance or official"
        ))),
    }
}

/// Loads every tensor of `bytes` into `net`, refusing missing or misshapen ones.
fn apply<M: ModuleSnapshot>(path: &Path, net: &mut M, bytes: Vec<u8>) -> Result<(), TrainError> {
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
    Ok(())
}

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

/// The metadata of an export, its format version checked.
fn metadata(
    path: &Path,
    bytes: &[u8],
) -> Result<std::collections::HashMap<String, String>, TrainError> {
    let bad = |what: String| TrainError::Checkpoint(format!("{}: {what}", path.display()));
    let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| bad(format!("not a SafeTensors file ({e})")))?;
    let map = meta
        .metadata()
        .clone()
        .ok_or_else(|| bad("no metadata: not exported by `vrb-host export`".into()))?;
    match map.get(VERSION_KEY).map(String::as_str) {
        Some(FORMAT_VERSION) => Ok(map),
        Some(v) => Err(bad(format!(
            "export format `{v}`, this build reads `{FORMAT_VERSION}`"
        ))),
        None => Err(bad(format!("no `{VERSION_KEY}` in the metadata"))),
    }
}

/// Loads an export of our network (not the released one).
pub fn load_safetensors(
    path: &Path,
    device: &Device,
) -> Result<(AffordanceNet, NetConfig), TrainError> {
    match load_exported(path, device)? {
        Exported::Affordance(net, cfg) => Ok((*net, cfg)),
        Exported::Official(..) => Err(TrainError::Checkpoint(format!(
            "{}: the released VRB network, not one of ours (train, k-NN and behaviour cloning take ours)",
            path.display()
        ))),
    }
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
        let dir_guard = tempfile::tempdir().unwrap();
        let dir = dir_guard.path().to_path_buf();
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
    }
}
