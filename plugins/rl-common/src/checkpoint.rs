//! A plugin checkpoint as bytes: `DRMCKPT1`, the length of a JSON metadata block, the block, then
//! the tensors in libtorch's multi-tensor format. The metadata names the plugin, its version and
//! the shapes it was built for, so loading into the wrong plugin or network fails with a reason.
use plugin_api::PluginError;
use std::io::Cursor;
use tch::Tensor;

const MAGIC: &[u8; 8] = b"DRMCKPT1";

pub fn to_bytes(meta: &serde_json::Value, tensors: &[(String, Tensor)]) -> Result<Vec<u8>, PluginError> {
    let meta = serde_json::to_vec(meta).map_err(|e| PluginError::checkpoint(e.to_string()))?;
    let mut out = Vec::with_capacity(16 + meta.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&(meta.len() as u64).to_le_bytes());
    out.extend_from_slice(&meta);
    let named: Vec<(&str, Tensor)> = tensors.iter().map(|(n, t)| (n.as_str(), t.to_device(tch::Device::Cpu))).collect();
    Tensor::save_multi_to_stream(&named, &mut out)
        .map_err(|e| PluginError::checkpoint(format!("writing tensors: {e}")))?;
    Ok(out)
}

pub fn from_bytes(bytes: &[u8]) -> Result<(serde_json::Value, Vec<(String, Tensor)>), PluginError> {
    if bytes.len() < 16 || &bytes[..8] != MAGIC {
        return Err(PluginError::checkpoint("not a drmarl learning-controller checkpoint"));
    }
    let mut len = [0u8; 8];
    len.copy_from_slice(&bytes[8..16]);
    let len = u64::from_le_bytes(len) as usize;
    let meta_end = 16usize
        .checked_add(len)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| PluginError::checkpoint("truncated checkpoint"))?;
    let meta =
        serde_json::from_slice(&bytes[16..meta_end]).map_err(|e| PluginError::checkpoint(format!("metadata: {e}")))?;
    let tensors = Tensor::load_multi_from_stream(Cursor::new(&bytes[meta_end..]))
        .map_err(|e| PluginError::checkpoint(format!("reading tensors: {e}")))?;
    Ok((meta, tensors))
}

/// Fails unless `meta[key]` equals `expected`, naming both.
pub fn expect_meta(meta: &serde_json::Value, key: &str, expected: &serde_json::Value) -> Result<(), PluginError> {
    match meta.get(key) {
        Some(v) if v == expected => Ok(()),
        Some(v) => Err(PluginError::checkpoint(format!("checkpoint has {key} = {v}, this controller has {expected}"))),
        None => Err(PluginError::checkpoint(format!("checkpoint metadata lacks {key}"))),
    }
}

/// A named tensor from a checkpoint.
pub fn tensor<'a>(named: &'a [(String, Tensor)], key: &str) -> Result<&'a Tensor, PluginError> {
    named
        .iter()
        .find(|(n, _)| n == key)
        .map(|(_, t)| t)
        .ok_or_else(|| PluginError::checkpoint(format!("checkpoint lacks {key}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_corruption() {
        let t = Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
        let bytes =
            to_bytes(&serde_json::json!({"plugin": "x", "agents": 3}), &[("w".into(), t.shallow_clone())]).unwrap();
        let (meta, named) = from_bytes(&bytes).unwrap();
        assert_eq!(meta["agents"], 3);
        assert_eq!(tensor(&named, "w").unwrap(), &t);
        assert!(expect_meta(&meta, "agents", &serde_json::json!(4)).unwrap_err().message.contains("agents = 3"));
        assert!(from_bytes(b"garbage").is_err());
        assert!(from_bytes(&bytes[..20]).is_err());
    }
}
