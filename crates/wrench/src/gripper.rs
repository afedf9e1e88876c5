//! The parallel-jaw gripper, read from the config file shared with py/sim
//! (`configs/gripper.toml`).

use crate::error::Error;
use std::path::{Path, PathBuf};

/// Geometry, force bound and contact model of the parallel-jaw gripper.
///
/// Frame conventions are those of [`crate::state`]: `x` closing axis, `y` pad
/// width, `z` approach.
#[derive(Debug, Clone, PartialEq)]
pub struct GripperConfig {
    /// Human-readable name.
    pub name: String,
    /// Largest opening between the pad surfaces, metres.
    pub max_opening_m: f64,
    /// Pad half-size along the gripper `y` axis, metres.
    pub pad_half_width_m: f64,
    /// Pad half-size along the gripper `z` axis, metres.
    pub pad_half_height_m: f64,
    /// Distance along `z` from the pad centre back to the palm face, metres.
    pub jaw_depth_m: f64,
    /// Finger and palm thickness, metres.
    pub finger_thickness_m: f64,
    /// Bound on the total normal force of the jaws, newtons.
    pub max_grip_force_n: f64,
    /// Sliding friction coefficient of the pads (optional key, default [`DEFAULT_PAD_FRICTION`]);
    /// MuJoCo's contact takes the larger of it and the object's (docs/sim.md, "Gripper family").
    pub pad_friction: f64,
    /// Rays per pad along `y`.
    pub patch_rows: usize,
    /// Rays per pad along `z`.
    pub patch_cols: usize,
    /// Linear pad compliance depth, metres.
    pub pad_compliance_m: f64,
    /// Lift height of the simulated lift, metres (scale of the slip estimate).
    pub lift_height_m: f64,
    /// Gravitational acceleration, m/s^2 (gravity acts along world `-z`).
    pub gravity_m_s2: f64,
}

/// Largest patch grid side accepted from a config.
pub const MAX_PATCH_SIDE: usize = 16;

/// The pads' friction of a gripper file without `pad_friction` (the MJCF pads' 0.1).
pub const DEFAULT_PAD_FRICTION: f64 = 0.1;

/// The gripper descriptor g that conditions the outcome head (issue 19), in order, with units:
/// largest opening (m), pad width `2 pad_half_width_m` (m), pad height `2 pad_half_height_m` (m),
/// finger depth `jaw_depth_m` (m), grip-force bound (N), pad friction (1). The same names as
/// head.json's `gripper.names` and the dataset's `gripper` key (obdata.dataset.GRIPPER_DESCRIPTOR).
pub const DESCRIPTOR: [&str; 6] =
    ["max_opening_m", "pad_width_m", "pad_height_m", "finger_depth_m", "max_grip_force_n", "pad_friction"];

impl GripperConfig {
    /// Reads and validates a gripper config file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, Error> {
        let path = path.as_ref();
        let text =
            std::fs::read_to_string(path).map_err(|source| Error::ConfigRead { file: path.to_path_buf(), source })?;
        Self::parse(&text, path)
    }

    /// Parses and validates config text; `file` names it in errors.
    pub fn parse(text: &str, file: impl AsRef<Path>) -> Result<Self, Error> {
        let file = file.as_ref().to_path_buf();
        let table: toml::Table = text.parse().map_err(|e: toml::de::Error| Error::InvalidConfig {
            file: file.clone(),
            field: String::from("<document>"),
            reason: e.to_string(),
        })?;
        let r = Reader { file, table };
        r.refuse_unknown()?;
        let cfg = Self {
            name: r.string("gripper", "name")?,
            max_opening_m: r.positive("gripper", "max_opening_m")?,
            pad_half_width_m: r.positive("gripper", "pad_half_width_m")?,
            pad_half_height_m: r.positive("gripper", "pad_half_height_m")?,
            jaw_depth_m: r.positive("gripper", "jaw_depth_m")?,
            finger_thickness_m: r.positive("gripper", "finger_thickness_m")?,
            max_grip_force_n: r.positive("gripper", "max_grip_force_n")?,
            pad_friction: if r.has("gripper", "pad_friction") {
                r.positive("gripper", "pad_friction")?
            } else {
                DEFAULT_PAD_FRICTION
            },
            patch_rows: r.count("contact", "patch_rows")?,
            patch_cols: r.count("contact", "patch_cols")?,
            pad_compliance_m: r.positive("contact", "pad_compliance_m")?,
            lift_height_m: r.positive("lift", "lift_height_m")?,
            gravity_m_s2: r.positive("lift", "gravity_m_s2")?,
        };
        if cfg.jaw_depth_m < cfg.pad_half_height_m {
            return Err(r.invalid(
                "gripper",
                "jaw_depth_m",
                format!("must be at least pad_half_height_m ({}), got {}", cfg.pad_half_height_m, cfg.jaw_depth_m),
            ));
        }
        Ok(cfg)
    }

    /// A copy with the contact patch grid replaced where given (`None` keeps
    /// the current side); each side must be in `1..=MAX_PATCH_SIDE`, as in a
    /// config file.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming `contact.patch_rows` / `contact.patch_cols`
    /// (file `<with_patch>`).
    pub fn with_patch(&self, patch_rows: Option<usize>, patch_cols: Option<usize>) -> Result<Self, Error> {
        for (v, field) in [(patch_rows, "contact.patch_rows"), (patch_cols, "contact.patch_cols")] {
            if let Some(n) = v
                && !(1..=MAX_PATCH_SIDE).contains(&n)
            {
                return Err(Error::InvalidConfig {
                    file: PathBuf::from("<with_patch>"),
                    field: field.into(),
                    reason: format!("expected 1..={MAX_PATCH_SIDE}, got {n}"),
                });
            }
        }
        let mut g = self.clone();
        g.patch_rows = patch_rows.unwrap_or(g.patch_rows);
        g.patch_cols = patch_cols.unwrap_or(g.patch_cols);
        Ok(g)
    }

    /// The gripper descriptor g ([`DESCRIPTOR`] order).
    pub fn descriptor(&self) -> [f64; 6] {
        [
            self.max_opening_m,
            2.0 * self.pad_half_width_m,
            2.0 * self.pad_half_height_m,
            self.jaw_depth_m,
            self.max_grip_force_n,
            self.pad_friction,
        ]
    }

    /// The config file of this repository, `configs/gripper.toml`, found from
    /// this crate's manifest directory at build time.
    pub fn repository_default_path() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/gripper.toml")
    }
}

struct Reader {
    file: PathBuf,
    table: toml::Table,
}

/// The tables of a gripper file and their keys; anything else is refused.
const KNOWN: [(&str, &[&str]); 3] = [
    (
        "gripper",
        &[
            "name",
            "max_opening_m",
            "pad_half_width_m",
            "pad_half_height_m",
            "jaw_depth_m",
            "finger_thickness_m",
            "max_grip_force_n",
            "pad_friction",
        ],
    ),
    ("contact", &["patch_rows", "patch_cols", "pad_compliance_m"]),
    ("lift", &["lift_height_m", "gravity_m_s2"]),
];

impl Reader {
    /// An unknown table or key (a misspelt one would otherwise be ignored) is an error naming it.
    fn refuse_unknown(&self) -> Result<(), Error> {
        for (name, value) in &self.table {
            let Some((_, keys)) = KNOWN.iter().find(|(section, _)| section == name) else {
                let known: Vec<&str> = KNOWN.iter().map(|(section, _)| *section).collect();
                return Err(Error::InvalidConfig {
                    file: self.file.clone(),
                    field: name.clone(),
                    reason: format!("unknown table (known: {})", known.join(", ")),
                });
            };
            if let Some(table) = value.as_table()
                && let Some(key) = table.keys().find(|k| !keys.contains(&k.as_str()))
            {
                return Err(self.invalid(name, key, format!("unknown key (known: {})", keys.join(", "))));
            }
        }
        Ok(())
    }

    fn invalid(&self, section: &str, key: &str, reason: String) -> Error {
        Error::InvalidConfig { file: self.file.clone(), field: format!("{section}.{key}"), reason }
    }

    fn value(&self, section: &str, key: &str) -> Result<&toml::Value, Error> {
        let sec = self
            .table
            .get(section)
            .and_then(|v| v.as_table())
            .ok_or_else(|| self.invalid(section, key, format!("missing table [{section}]")))?;
        sec.get(key).ok_or_else(|| self.invalid(section, key, String::from("missing")))
    }

    fn has(&self, section: &str, key: &str) -> bool {
        self.table.get(section).and_then(|v| v.as_table()).is_some_and(|t| t.contains_key(key))
    }

    fn string(&self, section: &str, key: &str) -> Result<String, Error> {
        match self.value(section, key)? {
            toml::Value::String(s) => Ok(s.clone()),
            other => Err(self.invalid(section, key, format!("expected a string, got {other}"))),
        }
    }

    fn positive(&self, section: &str, key: &str) -> Result<f64, Error> {
        let v = match self.value(section, key)? {
            toml::Value::Float(f) => *f,
            toml::Value::Integer(i) => *i as f64,
            other => {
                return Err(self.invalid(section, key, format!("expected a number, got {other}")));
            }
        };
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.invalid(section, key, format!("must be positive and finite, got {v}")))
        }
    }

    fn count(&self, section: &str, key: &str) -> Result<usize, Error> {
        match self.value(section, key)? {
            toml::Value::Integer(i) if (1..=MAX_PATCH_SIDE as i64).contains(i) => Ok(*i as usize),
            other => {
                Err(self.invalid(section, key, format!("expected an integer in 1..={MAX_PATCH_SIDE}, got {other}")))
            }
        }
    }
}
