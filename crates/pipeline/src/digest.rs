//! Content hashes (SHA-256, hex): of the inputs and models a catalogue's manifest names, of the outputs its jobs
//! write, and of the settings that make a job what it is ([`crate::catalogue`]).

use std::io::Read;
use std::path::Path;

use sha2::{Digest, Sha256};

use crate::error::{Error, Result};

/// SHA-256 of `bytes`, hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

/// The digest of a model's JSON and weights together.
pub(crate) fn model_digest(json: &[u8], weights: &[u8]) -> String {
    let mut h = Sha256::new();
    h.update((json.len() as u64).to_le_bytes());
    h.update(json);
    h.update(weights);
    hex(&h.finalize())
}

/// Size and SHA-256 of the file at `path`, read in 1 MiB blocks.
pub fn file_digest(path: &Path) -> Result<(u64, String)> {
    let io = |e| Error::File {
        path: path.to_path_buf(),
        source: e,
    };
    let mut f = std::fs::File::open(path).map_err(io)?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut size = 0u64;
    loop {
        let n = f.read(&mut buf).map_err(io)?;
        if n == 0 {
            break;
        }
        size += n as u64;
        h.update(&buf[..n]);
    }
    Ok((size, hex(&h.finalize())))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}
