//! Mesh parsing (OBJ, OFF, PLY faces, STL) from arbitrary bytes; the first byte picks the format.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pointclean_io::{Mesh, MeshFormat};

fuzz_target!(|data: &[u8]| {
    let Some((&pick, bytes)) = data.split_first() else { return };
    let format = [MeshFormat::Obj, MeshFormat::Off, MeshFormat::Ply, MeshFormat::Stl][pick as usize % 4];
    if let Ok(mesh) = Mesh::from_bytes(std::path::Path::new("fuzz.mesh"), bytes, format) {
        // Every triangle index must be valid.
        let n = mesh.vertices.len() as u32;
        assert!(mesh.triangles.iter().flatten().all(|&i| i < n));
    }
});
