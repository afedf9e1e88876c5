//! Shared helpers of the integration tests: golden bundle paths and
//! scratch copies of bundles that a test may corrupt.

#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use outcome_head::Manifest;
use outcome_head::bundle::{MANIFEST, sha256_hex};
use safetensors::SafeTensors;

pub fn golden(case: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/vectors/head").join(case)
}

pub const CASES: [&str; 5] = ["d16-default", "d32-default", "d64-default", "d32-layers", "d32-rot6d"];

/// f32 tensors of a safetensors file, with their shapes.
pub fn read_f32(path: &Path) -> BTreeMap<String, (Vec<usize>, Vec<f32>)> {
    let bytes = fs::read(path).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    st.tensors()
        .into_iter()
        .map(|(name, view)| {
            let v = view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
            (name, (view.shape().to_vec(), v))
        })
        .collect()
}

static COUNTER: AtomicUsize = AtomicUsize::new(0);

/// A fresh copy of a golden bundle in the system temp folder.
pub fn scratch_copy(case: &str) -> PathBuf {
    let n = COUNTER.fetch_add(1, Ordering::SeqCst);
    let dir = std::env::temp_dir().join(format!("ob-head-test-{}-{n}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    for entry in fs::read_dir(golden(case)).unwrap() {
        let entry = entry.unwrap();
        fs::copy(entry.path(), dir.join(entry.file_name())).unwrap();
    }
    dir
}

/// Re-hashes `name` into the bundle's manifest, so that a test reaches the
/// validation step after the hash check.
pub fn rehash(dir: &Path, name: &str) {
    let mpath = dir.join(MANIFEST);
    let mut manifest: Manifest = serde_json::from_slice(&fs::read(&mpath).unwrap()).unwrap();
    manifest.files.insert(name.to_string(), sha256_hex(&fs::read(dir.join(name)).unwrap()));
    fs::write(&mpath, serde_json::to_vec_pretty(&manifest).unwrap()).unwrap();
}
