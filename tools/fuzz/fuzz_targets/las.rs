//! LAS/LAZ reading from arbitrary bytes (header, VLRs, EVLRs, records, LAZ streams) through our reader, and the
//! header description `info` prints: must return points or an error, never panic or hang. The bytes go through a
//! file because the reader seeks.
#![no_main]

use std::io::Write;

use libfuzzer_sys::fuzz_target;
use pointclean_io::{PointChunk, PointSource};

fuzz_target!(|data: &[u8]| {
    let mut file = tempfile::Builder::new().suffix(".las").tempfile().expect("a temporary file");
    file.write_all(data).expect("write the input");
    file.flush().expect("flush");
    if let Ok(mut source) = pointclean_io::las::LasSource::open(file.path()) {
        let info = source.info().clone();
        if let Some(header) = &info.las_header {
            let _ = pointclean_io::crs::metres_per_unit(header);
        }
        let mut chunk = PointChunk::default();
        while let Ok(n) = source.read_chunk(1000, &mut chunk) {
            if n == 0 {
                break;
            }
            let _ = pointclean_io::columns(&info, &chunk);
            let _ = pointclean_io::edit::returns(&chunk);
            let _ = pointclean_io::edit::classification(&info, &chunk);
        }
    }
});
