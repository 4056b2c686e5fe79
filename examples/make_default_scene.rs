//! Writes the built-in default scene to `assets/default.glb` (or the path given).
//!
//! `cargo run --example make_default_scene [-- PATH]`

fn main() {
    let path = std::env::args()
        .nth(1)
        .unwrap_or_else(|| quadray::default_scene::DEFAULT_SCENE_PATH.to_string());
    let bytes = quadray::default_scene::default_scene_glb();
    if let Err(e) = std::fs::write(&path, &bytes) {
        eprintln!("error: cannot write {path}: {e}");
        std::process::exit(1);
    }
    eprintln!("wrote {path} ({} bytes)", bytes.len());
}
