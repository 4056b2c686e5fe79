//! Helpers shared by the integration tests: the shared scenes and a seeded RNG.
#![allow(dead_code)]

use std::path::PathBuf;

use glam::Vec3;
use quadray::kernel::Camera;

/// `../shared/scenes` beside the checkout. Its absence is a failure, said out loud: the
/// scene tests must never pass by skipping.
pub fn scenes_dir() -> PathBuf {
    let dir = std::env::var_os("QUADRAY_SCENES")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/scenes"));
    assert!(
        dir.join("scenes.json").is_file(),
        "shared scenes not found at {} (set QUADRAY_SCENES or put ../shared beside the checkout)",
        dir.display()
    );
    dir
}

/// One entry of scenes.json.
pub struct SharedScene {
    pub name: String,
    pub file: PathBuf,
    pub triangles: usize,
    pub camera: Camera,
    pub light: Vec3,
    pub bbox_min: Vec3,
    pub bbox_max: Vec3,
}

fn v3(v: &serde_json::Value) -> Vec3 {
    Vec3::new(
        v[0].as_f64().unwrap() as f32,
        v[1].as_f64().unwrap() as f32,
        v[2].as_f64().unwrap() as f32,
    )
}

/// Every scene of the manifest, smallest first.
pub fn shared_scenes() -> Vec<SharedScene> {
    let dir = scenes_dir();
    let text = std::fs::read_to_string(dir.join("scenes.json")).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    let mut out: Vec<SharedScene> = json
        .as_array()
        .unwrap()
        .iter()
        .map(|s| SharedScene {
            name: s["name"].as_str().unwrap().to_string(),
            file: dir.join(s["file"].as_str().unwrap()),
            triangles: s["triangles"].as_u64().unwrap() as usize,
            camera: Camera {
                eye: v3(&s["camera"]["eye"]),
                target: v3(&s["camera"]["target"]),
                up: v3(&s["camera"]["up"]),
                vfov_deg: s["camera"]["vfov_deg"].as_f64().unwrap() as f32,
            },
            light: v3(&s["light"]["position"]),
            bbox_min: v3(&s["bbox_min"]),
            bbox_max: v3(&s["bbox_max"]),
        })
        .collect();
    out.sort_by_key(|s| s.triangles);
    out
}

/// SplitMix64: small, seeded, reproducible.
pub struct Rng(pub u64);
impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E3779B97F4A7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
        z ^ (z >> 31)
    }
    pub fn f(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.f()
    }
}
