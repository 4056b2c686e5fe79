//! From traced radiance to display values: an exposure in stops, then a tone curve, both
//! ahead of the sRGB encode. The identity mapping (exposure 0, [`ToneMap::Clamp`]) leaves
//! every value as it was, so frames are bit for bit those of a renderer without it.

use glam::Vec3;

/// The curve that takes exposed radiance into [0, 1] before the sRGB encode.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ToneMap {
    /// Values above 1 clip to white (the encode's own clamp): right for scenes lit to stay
    /// within range, and what every frame was before tone maps existed.
    #[default]
    Clamp,
    /// `x / (1 + x)` per channel: nothing clips, highlights roll off (Reinhard et al.
    /// 2002, the global operator without a white point).
    Reinhard,
    /// Narkowicz's (2016) fit of the ACES filmic curve per channel, on radiance scaled by
    /// 0.6 as the fit expects: a toe and a shoulder, white from an input of about 12.
    Aces,
}

impl ToneMap {
    /// Every curve, in the order the viewer cycles them.
    pub const ALL: [ToneMap; 3] = [ToneMap::Clamp, ToneMap::Reinhard, ToneMap::Aces];

    /// The name the command lines take.
    pub fn name(self) -> &'static str {
        match self {
            ToneMap::Clamp => "clamp",
            ToneMap::Reinhard => "reinhard",
            ToneMap::Aces => "aces",
        }
    }

    /// The curve named `name` ([`ToneMap::name`]).
    pub fn from_name(name: &str) -> Option<ToneMap> {
        ToneMap::ALL.into_iter().find(|t| t.name() == name)
    }

    /// One channel through the curve. NaN and negative values give 0; `+inf` gives 1
    /// under both rolling curves (the encode turns NaN into 0 and clamps the rest under
    /// `Clamp`).
    #[inline]
    pub fn apply(self, x: f32) -> f32 {
        match self {
            ToneMap::Clamp => x,
            // `max` turns NaN into 0; the form `1 - 1 / (1 + x)` keeps `+inf` at 1.
            ToneMap::Reinhard => 1.0 - 1.0 / (1.0 + x.max(0.0)),
            ToneMap::Aces => {
                // The rational fit reaches 1 at x = 7.24 (after the 0.6 scale): capping
                // above that keeps `+inf` from becoming `inf / inf`.
                let x = (x.max(0.0) * 0.6).min(8.0);
                ((x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14)).min(1.0)
            }
        }
    }
}

/// How a frame's radiance is shown: scaled by `2^exposure`, then through `tone_map`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DisplayMapping {
    /// Exposure in stops: +1 doubles every value, -1 halves it.
    pub exposure: f32,
    /// The curve after the exposure.
    pub tone_map: ToneMap,
}

impl DisplayMapping {
    /// Radiance shown as it is: no scale, values above 1 clipped.
    pub const IDENTITY: DisplayMapping = DisplayMapping {
        exposure: 0.0,
        tone_map: ToneMap::Clamp,
    };

    /// True when [`DisplayMapping::apply`] changes nothing, so a frame can skip it.
    pub fn is_identity(&self) -> bool {
        self.exposure == 0.0 && self.tone_map == ToneMap::Clamp
    }

    /// One colour mapped. A non-finite exposure is taken as 0.
    #[inline]
    pub fn apply(&self, c: Vec3) -> Vec3 {
        curve(self.tone_map, c * self.scale())
    }

    /// Every colour of `colors` mapped in place (the scale found once).
    pub fn apply_run(&self, colors: &mut [Vec3]) {
        if self.is_identity() {
            return;
        }
        let scale = self.scale();
        for c in colors {
            *c = curve(self.tone_map, *c * scale);
        }
    }

    fn scale(&self) -> f32 {
        if self.exposure.is_finite() {
            self.exposure.exp2()
        } else {
            1.0
        }
    }
}

/// Each channel of `c` through `t`.
#[inline(always)]
fn curve(t: ToneMap, c: Vec3) -> Vec3 {
    Vec3::new(t.apply(c.x), t.apply(c.y), t.apply(c.z))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_identity_changes_no_value() {
        let odd = [
            0.0,
            0.25,
            1.0,
            3.5,
            -0.5,
            1e30,
            f32::INFINITY,
            f32::MIN_POSITIVE,
        ];
        for &x in &odd {
            let c = Vec3::new(x, x * 0.5, 0.1);
            let mapped = DisplayMapping::IDENTITY.apply(c);
            assert_eq!(
                mapped.to_array().map(f32::to_bits),
                c.to_array().map(f32::to_bits)
            );
        }
        let nan = DisplayMapping::IDENTITY.apply(Vec3::splat(f32::NAN));
        assert!(nan.is_nan_mask().all());
        assert!(DisplayMapping::IDENTITY.is_identity());
        assert!(DisplayMapping::default().is_identity());
    }

    #[test]
    fn exposure_scales_by_powers_of_two() {
        for ev in [-3.0f32, -1.0, 0.5, 1.0, 2.0] {
            let d = DisplayMapping {
                exposure: ev,
                tone_map: ToneMap::Clamp,
            };
            let got = d.apply(Vec3::new(0.1, 0.2, 0.4));
            let want = Vec3::new(0.1, 0.2, 0.4) * 2f32.powf(ev);
            assert!(
                (got - want).abs().max_element() < 1e-6,
                "{ev}: {got} against {want}"
            );
        }
        let broken = DisplayMapping {
            exposure: f32::NAN,
            tone_map: ToneMap::Clamp,
        };
        assert_eq!(broken.apply(Vec3::splat(0.3)), Vec3::splat(0.3));
    }

    #[test]
    fn rolling_curves_rise_from_0_to_1_and_never_clip() {
        for t in [ToneMap::Reinhard, ToneMap::Aces] {
            assert_eq!(t.apply(0.0), 0.0, "{t:?}");
            assert_eq!(t.apply(-2.0), 0.0, "{t:?}");
            assert_eq!(t.apply(f32::NAN), 0.0, "{t:?}");
            assert_eq!(t.apply(f32::INFINITY), 1.0, "{t:?}");
            let mut last = 0.0;
            // Rising (never falling) all the way, and under 1 where a clamp would clip.
            for k in 1..4000 {
                let x = k as f32 * 0.01;
                let y = t.apply(x);
                assert!(y >= last && y <= 1.0, "{t:?} at {x}: {y} after {last}");
                last = y;
            }
            assert!(
                t.apply(2.0) < 0.95,
                "{t:?} clips a value of 2: {}",
                t.apply(2.0)
            );
        }
        assert_eq!(ToneMap::Reinhard.apply(1.0), 0.5);
        assert!((ToneMap::Reinhard.apply(3.0) - 0.75).abs() < 1e-7);
        // The fit's mid-grey: 0.18 shows at 0.140 (0.6 x 0.18 through the rational curve),
        // and white is reached from about 12.
        assert!(
            (ToneMap::Aces.apply(0.18) - 0.1401).abs() < 1e-3,
            "{}",
            ToneMap::Aces.apply(0.18)
        );
        assert!(ToneMap::Aces.apply(11.0) < 1.0 && ToneMap::Aces.apply(12.5) == 1.0);
    }

    #[test]
    fn names_round_trip() {
        for t in ToneMap::ALL {
            assert_eq!(ToneMap::from_name(t.name()), Some(t));
        }
        assert_eq!(ToneMap::from_name("filmic"), None);
    }

    #[test]
    fn a_run_maps_as_each_colour_does() {
        let d = DisplayMapping {
            exposure: 1.5,
            tone_map: ToneMap::Aces,
        };
        let mut run: Vec<Vec3> = (0..37)
            .map(|i| Vec3::new(i as f32 * 0.1, 0.5, i as f32))
            .collect();
        let each: Vec<Vec3> = run.iter().map(|&c| d.apply(c)).collect();
        d.apply_run(&mut run);
        assert_eq!(run, each);
    }
}
