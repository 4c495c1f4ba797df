//! `capstep envelope --debris`: the highest box the robot steps onto blind and recovers from, per
//! variant of the controller, foot and cover of the sole.
//!
//! The box appears under the swinging foot at the apex of the first swing of that foot that lifts
//! off at or after the sweep's start (`swing.rho` of its single support, the sole then
//! `swing.height_m` above the ground), so that the foot lands on it unannounced. It stays there;
//! the run is judged `settle` after that touchdown. Its height rises on a grid until a run falls
//! and is then bisected, as the push envelope's impulse ([`super::envelope`]). A box must clear
//! the apex by [`CLEARANCE_M`]: a higher one would appear inside the foot (or, on a real floor,
//! meet the foot on its way), so such heights are not tried.

use std::path::{Path, PathBuf};

use capstep_common::Side;
use capstep_common::footstep::SegmentKind;
use capstep_common::params::FootParams;
use capstep_sim::scenario::{Debris, Foot};
use serde::{Deserialize, Serialize};

use super::envelope::{EnvelopeError, Grid, Plant, Variant, on_cores, robot_recovers, search};

/// How far below the swing's apex the highest box tried stays \[m\]: the foot tracks its plan
/// to a few millimetres, and a box appearing inside the sole would throw it up.
pub const CLEARANCE_M: f64 = 0.005;

/// The highest box a debris sweep may try with `params`: the swing's apex less [`CLEARANCE_M`].
pub fn highest_box_m(params: &capstep_common::params::WalkingParams) -> f64 {
    params.swing.height_m - CLEARANCE_M
}

/// The name of a foot on the command line and in the outputs.
pub fn foot_name(foot: Foot) -> &'static str {
    match foot {
        Foot::Left => "left",
        Foot::Right => "right",
    }
}

/// A foot from its name ([`foot_name`]).
///
/// # Errors
/// Neither `left` nor `right`.
pub fn parse_foot(name: &str) -> Result<Foot, String> {
    [Foot::Left, Foot::Right]
        .into_iter()
        .find(|f| foot_name(*f) == name)
        .ok_or_else(|| format!("`{name}` is not a foot: left or right"))
}

/// How much of the sole the box carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Cover {
    /// The whole sole: a box 3 cm larger than the sole on every side.
    Whole,
    /// The outer part of the width: the paper's debris (0.12 m square, centred 0.04 m outward of
    /// the sole's centre, so 0.09 of a 0.14 m sole's width), the foot landing rolled inward.
    Outer,
    /// The same box 0.04 m inward, the foot landing rolled outward.
    Inner,
}

impl Cover {
    /// Its name on the command line and in the outputs.
    pub fn name(self) -> &'static str {
        match self {
            Self::Whole => "whole",
            Self::Outer => "outer",
            Self::Inner => "inner",
        }
    }

    /// The box's footprint (x, y) and its shift from the foot \[m\] under `foot`.
    pub fn footprint(self, foot: Foot, sole: &FootParams) -> ([f64; 2], [f64; 2]) {
        const PART_M: f64 = 0.12;
        const SHIFT_M: f64 = 0.04;
        let outward = match foot {
            Foot::Left => 1.0,
            Foot::Right => -1.0,
        };
        match self {
            Self::Whole => ([sole.length_m + 0.06, sole.width_m + 0.06], [0.0, 0.0]),
            Self::Outer => ([PART_M, PART_M], [0.0, outward * SHIFT_M]),
            Self::Inner => ([PART_M, PART_M], [0.0, -outward * SHIFT_M]),
        }
    }
}

/// One cell of a debris sweep.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DebrisCell {
    /// The variant of the controller.
    pub variant: Variant,
    /// The foot that lands on the box.
    pub foot: Foot,
    /// How much of its sole the box carries.
    pub cover: Cover,
    /// The first swing lifting off at or after this time lands on the box \[s\].
    pub from_s: f64,
    /// Highest box tried \[m\] (at most the swing's apex).
    pub max_height_m: f64,
    /// Spacing of the rising heights \[m\].
    pub scan_m: f64,
    /// Bisection steps after the scan.
    pub steps: u32,
    /// Time after the touchdown on the box to judge the recovery \[s\].
    pub settle_s: f64,
}

/// What a cell found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DebrisResult {
    /// What was measured.
    pub cell: DebrisCell,
    /// When the box appeared \[s\] (the swing's apex).
    pub at_s: f64,
    /// The planned touchdown on the box \[s\].
    pub touchdown_s: f64,
    /// Highest box recovered \[m\] (0: not even the lowest tried).
    pub recovered_m: f64,
    /// Lowest box tried that fell \[m\] (none: the highest tried was recovered).
    pub fell_m: Option<f64>,
    /// Runs made.
    pub runs: usize,
}

/// The apex of the first swing of `foot` lifting off at or after `from_s`, and its planned
/// touchdown, on the plant's plan.
fn swing_of(plant: &Plant, foot: Foot, from_s: f64) -> Result<(f64, f64), EnvelopeError> {
    let side = match foot {
        Foot::Left => Side::Left,
        Foot::Right => Side::Right,
    };
    let (plan, params) = plant.plan().ok_or_else(|| {
        EnvelopeError::Settings("--debris needs a scenario that walks a planned request".into())
    })?;
    plan.segments()
        .iter()
        .find(|s| match s.kind {
            SegmentKind::Single { to, .. } => {
                s.t0 >= from_s && plan.footholds()[to].side == side && s.t1.is_finite()
            }
            _ => false,
        })
        .map(|s| (s.t0 + params.swing.rho * (s.t1 - s.t0), s.t1))
        .ok_or_else(|| {
            EnvelopeError::Settings(format!(
                "the walk has no {} swing lifting off at or after {from_s} s",
                foot_name(foot)
            ))
        })
}

/// The directory of a cell's runs under `dir`.
fn cell_dir(dir: &Path, c: &DebrisCell) -> PathBuf {
    dir.join(c.variant.name())
        .join(format!("{}-{}", foot_name(c.foot), c.cover.name()))
}

/// Runs one cell on the robot `plant` (its scenario's disturbances dropped): the highest box
/// recovered. The smallest box that fell is run again with its log into `out/VARIANT/FOOT-COVER/falls/`.
///
/// # Errors
/// [`EnvelopeError`]: a LIPM plant, settings out of range, or a run failed.
pub fn debris_cell(
    plant: &Plant,
    cell: &DebrisCell,
    out: &Path,
) -> Result<DebrisResult, EnvelopeError> {
    let Plant::Robot(base) = plant else {
        return Err(EnvelopeError::Settings(
            "--debris runs on the simulated robot, not the LIPM".into(),
        ));
    };
    let mut scenario = (**base).clone();
    cell.variant.apply(&mut scenario.walking);
    scenario.walking.validate().map_err(|e| {
        EnvelopeError::Settings(format!("the variant {}: {e}", cell.variant.name()))
    })?;
    let highest = highest_box_m(&scenario.walking);
    if !(cell.max_height_m > 0.0 && cell.max_height_m <= highest + 1e-12) {
        return Err(EnvelopeError::Settings(format!(
            "highest box {} m must lie in (0, {highest}] m, {CLEARANCE_M} m below the swing's \
             apex (`swing.height_m`): a higher one would appear inside the foot",
            cell.max_height_m
        )));
    }
    if !(cell.scan_m >= cell.max_height_m / 1000.0 && cell.scan_m <= cell.max_height_m) {
        return Err(EnvelopeError::Settings(format!(
            "height spacing {} m must lie in [{}, {}] m",
            cell.scan_m,
            cell.max_height_m / 1000.0,
            cell.max_height_m
        )));
    }
    crate::experiments::envelope::check_judgement(cell.steps, cell.settle_s)?;
    let varied = Plant::Robot(Box::new(scenario.clone()));
    let (at_s, touchdown_s) = swing_of(&varied, cell.foot, cell.from_s)?;
    let (size, offset) = cell.cover.footprint(cell.foot, &scenario.walking.foot);
    let dir = cell_dir(out, cell);
    let run = |height: f64, out: &Path, log: bool| {
        let mut s = scenario.clone();
        s.events.pushes.clear();
        s.events.debris = vec![Debris {
            size_m: [size[0], size[1], height],
            at_s,
            position_m: None,
            under: Some(cell.foot),
            offset_m: offset,
        }];
        s.duration_s = touchdown_s + cell.settle_s;
        robot_recovers(&s, out, log).map_err(|message| EnvelopeError::DebrisRun {
            height_m: height,
            message,
        })
    };
    let scratch = dir.join("scratch");
    let found = search(
        Grid {
            max: cell.max_height_m,
            scan: cell.scan_m,
            steps: cell.steps,
        },
        |h| run(h, &scratch, false),
    )?;
    let _ = std::fs::remove_dir_all(&scratch);
    if let Some(h) = found.fell {
        let fall = dir.join("falls").join(format!("height-{h:.4}m"));
        if run(h, &fall, true)? {
            return Err(EnvelopeError::DebrisRun {
                height_m: h,
                message: "fell in the search and stood when run again with its log: the runs \
                          are not repeatable"
                    .into(),
            });
        }
    }
    Ok(DebrisResult {
        cell: *cell,
        at_s,
        touchdown_s,
        recovered_m: found.recovered,
        fell_m: found.fell,
        runs: found.runs,
    })
}

/// Runs the cells, shared among the cores; `done` is called as each ends.
///
/// # Errors
/// The first cell's error.
pub fn debris_sweep(
    plant: &Plant,
    cells: &[DebrisCell],
    out: &Path,
    done: &(dyn Fn() + Sync),
) -> Result<Vec<DebrisResult>, EnvelopeError> {
    on_cores(cells.len(), |i, _| debris_cell(plant, &cells[i], out), done)
        .into_iter()
        .collect()
}

/// The results as a table: one row per variant and foot, one column per cover.
pub fn debris_table(results: &[DebrisResult]) -> String {
    let mut out = format!(
        "{:<28} {:>10} {:>10} {:>10}\n",
        "highest box recovered [m]", "whole", "outer", "inner"
    );
    let mut keys: Vec<(Variant, Foot)> = Vec::new();
    for r in results {
        if !keys.contains(&(r.cell.variant, r.cell.foot)) {
            keys.push((r.cell.variant, r.cell.foot));
        }
    }
    for (v, f) in keys {
        out.push_str(&format!(
            "{:<28}",
            format!("{}, {} foot", v.name(), foot_name(f))
        ));
        for c in [Cover::Whole, Cover::Outer, Cover::Inner] {
            let cell = results
                .iter()
                .find(|r| r.cell.variant == v && r.cell.foot == f && r.cell.cover == c);
            out.push_str(&cell.map_or(format!(" {:>10}", "-"), |r| {
                format!(" {:>10.4}", r.recovered_m)
            }));
        }
        out.push('\n');
    }
    out
}

/// The results as CSV: one row per cell.
pub fn debris_csv(results: &[DebrisResult]) -> String {
    let mut out = String::from("variant,foot,cover,at_s,touchdown_s,recovered_m,fell_m,runs\n");
    for r in results {
        out.push_str(&format!(
            "{},{},{},{},{},{},{},{}\n",
            r.cell.variant.name(),
            foot_name(r.cell.foot),
            r.cell.cover.name(),
            r.at_s,
            r.touchdown_s,
            r.recovered_m,
            r.fell_m.map_or_else(String::new, |v| v.to_string()),
            r.runs
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_part_boxes_lie_outward_and_inward_of_either_foot_and_the_whole_one_covers_the_sole() {
        let sole = FootParams {
            length_m: 0.19,
            width_m: 0.14,
        };
        let (size, shift) = Cover::Whole.footprint(Foot::Right, &sole);
        assert!(size[0] > sole.length_m && size[1] > sole.width_m);
        assert_eq!(shift, [0.0, 0.0]);
        for foot in [Foot::Left, Foot::Right] {
            let outward = if foot == Foot::Left { 1.0 } else { -1.0 };
            let (size, out) = Cover::Outer.footprint(foot, &sole);
            let (_, inn) = Cover::Inner.footprint(foot, &sole);
            assert!(out[1] * outward > 0.0 && inn[1] * outward < 0.0, "{foot:?}");
            // The paper's box: 0.09 of the 0.14 m width carried.
            let carried = (sole.width_m / 2.0).min(out[1].abs() + size[1] / 2.0)
                - (-sole.width_m / 2.0).max(out[1].abs() - size[1] / 2.0);
            assert!((carried - 0.09).abs() < 1e-12, "{carried}");
        }
    }
}
