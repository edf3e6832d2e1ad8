//! PLY point reading from arbitrary bytes: must return points or an error, never panic or hang.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pointclean_io::{ply::PlySource, PointChunk, PointSource};

fuzz_target!(|data: &[u8]| {
    let path = std::path::Path::new("fuzz.ply");
    if let Ok(mut source) = PlySource::from_bytes(path, data.to_vec()) {
        let mut chunk = PointChunk::default();
        while let Ok(n) = source.read_chunk(1000, &mut chunk) {
            if n == 0 {
                break;
            }
        }
    }
});
