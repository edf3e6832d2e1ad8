//! XYZ/CSV reading from arbitrary bytes: must return points or an error, never panic or hang.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pointclean_io::{xyz::XyzSource, PointChunk, PointSource};

fuzz_target!(|data: &[u8]| {
    let path = std::path::Path::new("fuzz.xyz");
    let input = Box::new(std::io::Cursor::new(data.to_vec()));
    if let Ok(mut source) = XyzSource::from_reader(path, input) {
        let mut chunk = PointChunk::default();
        while let Ok(n) = source.read_chunk(1000, &mut chunk) {
            if n == 0 {
                break;
            }
        }
    }
});
