//! PNG plots of a run, laid out like the paper's Figures 7, 9, 10 and 11. Text is drawn with a font
//! compiled into the binary (pure-Rust rasteriser), so nothing depends on the system's fonts.

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use crate::runs::offline::{Row, Run};
use crate::runs::output::ReportError;

static FONT: Once = Once::new();

pub(crate) fn register_font() {
    FONT.call_once(|| {
        // The font bytes are a constant of the dependency; a failure would only drop the text.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            epaint_default_fonts::UBUNTU_LIGHT,
        );
    });
}

/// One line of a chart.
pub(crate) struct Line {
    pub(crate) label: &'static str,
    pub(crate) color: RGBColor,
    pub(crate) width: u32,
    pub(crate) points: Vec<(f64, f64)>,
}

fn line(
    label: &'static str,
    color: RGBColor,
    width: u32,
    rows: &[Row],
    f: impl Fn(&Row) -> f64,
) -> Line {
    Line {
        label,
        color,
        width,
        points: rows.iter().map(|r| (r.t, f(r))).collect(),
    }
}

pub(crate) fn chart(
    path: &Path,
    title: &str,
    y_label: &str,
    lines: &[Line],
) -> Result<PathBuf, ReportError> {
    register_font();
    let err = |e: String| ReportError::Plot {
        path: path.to_path_buf(),
        message: e,
    };
    let (mut t0, mut t1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for l in lines {
        for &(t, y) in &l.points {
            if t.is_finite() && y.is_finite() {
                t0 = t0.min(t);
                t1 = t1.max(t);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        }
    }
    if t0.partial_cmp(&t1) != Some(std::cmp::Ordering::Less) {
        t0 = 0.0;
        t1 = 1.0;
    }
    if y0.partial_cmp(&y1) != Some(std::cmp::Ordering::Less) {
        y0 -= 0.1;
        y1 += 0.1;
    }
    let pad = 0.08 * (y1 - y0);
    let root = BitMapBackend::new(path, (1200, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let mut c = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(70)
        .build_cartesian_2d(t0..t1, (y0 - pad)..(y1 + pad))
        .map_err(|e| err(e.to_string()))?;
    c.configure_mesh()
        .x_desc("Time (s)")
        .y_desc(y_label)
        .label_style(("sans-serif", 16))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(|e| err(e.to_string()))?;
    draw_lines(&mut c, lines).map_err(err)?;
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(path.to_path_buf())
}

/// Draws `lines` into `c` (points with a non-finite y left out), with a legend of those that have
/// a label, top right.
pub(crate) fn draw_lines<'a, 'b: 'a>(
    c: &mut ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    lines: &[Line],
) -> Result<(), String> {
    for l in lines {
        let style = ShapeStyle::from(&l.color).stroke_width(l.width);
        let color = l.color;
        let series = c
            .draw_series(LineSeries::new(
                l.points.iter().copied().filter(|p| p.1.is_finite()),
                style,
            ))
            .map_err(|e| e.to_string())?;
        if !l.label.is_empty() {
            series.label(l.label).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(3))
            });
        }
    }
    c.configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 16))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(|e| e.to_string())
}

/// Draws every plot of `run` into `dir`; returns the files.
pub fn plot_all(run: &Run, dir: &Path) -> Result<Vec<PathBuf>, ReportError> {
    let rows = &run.rows;
    let mut out = Vec::new();
    let grey = RGBColor(150, 150, 150);
    for (a, name, plane) in [(0usize, "x", "sagittal"), (1, "y", "lateral")] {
        let unit = format!("{} (m)", name.to_uppercase());
        out.push(chart(
            &dir.join(format!("zmp_{name}.png")),
            &format!(
                "{}: desired and output ZMP, {plane} (paper Fig. 7 / 10)",
                run.summary.scenario
            ),
            &unit,
            &[
                line("Support polygon (soles)", grey, 1, rows, |r| {
                    r.support_lo[a]
                }),
                line("", grey, 1, rows, |r| r.support_hi[a]),
                line("Allowed ZMP region (l)", BLACK, 1, rows, |r| r.region_lo[a]),
                line("", BLACK, 1, rows, |r| r.region_hi[a]),
                line("Desired ZMP", BLUE, 2, rows, |r| r.zmp_des[a]),
                line("Output ZMP (MPC)", RED, 2, rows, |r| r.zmp[a]),
                line("Robot ZMP (plant)", RGBColor(20, 140, 20), 1, rows, |r| {
                    r.plant_zmp[a]
                }),
            ],
        )?);
        out.push(chart(
            &dir.join(format!("feet_com_{name}.png")),
            &format!(
                "{}: feet and CoM, {plane} (paper Fig. 11 / 16)",
                run.summary.scenario
            ),
            &unit,
            &[
                line("Right foot", RGBColor(200, 30, 30), 2, rows, |r| r.right[a]),
                line("Left foot", RGBColor(30, 30, 200), 2, rows, |r| r.left[a]),
                line("CoM", RGBColor(20, 140, 20), 2, rows, |r| r.com[a]),
                line("Capture point", RGBColor(230, 150, 0), 1, rows, |r| r.cp[a]),
            ],
        )?);
        out.push(chart(
            &dir.join(format!("cp_error_{name}.png")),
            &format!(
                "{}: capture-point error and delta ZMP, {plane} (paper Fig. 9 / 14)",
                run.summary.scenario
            ),
            &unit,
            &[
                line("CP error (filtered)", RED, 2, rows, |r| r.cp_error[a]),
                line("Delta ZMP", BLUE, 2, rows, |r| r.dz[a]),
            ],
        )?);
    }
    Ok(out)
}

/// Plots of a simulated run from its samples, like the paper's Figures 9-11 per axis: the plans' desired
/// ZMP within the extent of their feet on the ground (the support polygon, in the planner's frame),
/// the true feet and CoM, the capture point (estimated and true) from the soles' mid-point and the
/// capture-point error the pattern generator acted on.
pub fn plot_sim(
    samples: &crate::runs::outcome::RunSamples,
    params: &capstep_common::params::WalkingParams,
    dir: &Path,
) -> Result<Vec<PathBuf>, ReportError> {
    let (truth, plans, estimates) = (&samples.truth, &samples.plans, &samples.estimates);
    let omega = (params.model.gravity_mps2 / params.model.com_height_m).sqrt();
    let t_of = |tick: u64| tick as f64 * 1e-3;
    let t_first = truth.first().map_or(0, |m| m.header.tick);
    let t = |tick: u64| t_of(tick.saturating_sub(t_first));
    let half = capstep_common::Axis::BOTH.map(|a| params.foot.half_extent(a));
    let mut out = Vec::new();
    for (a, axis) in ["x", "y"].into_iter().enumerate() {
        let every = |k: usize| k.is_multiple_of(5);
        let sole = |m: &capstep_msg::SimTruth, side: usize| m.sole_position[3 * side + a];
        // The support polygon in the planner's frame (the frame of the desired ZMP): the extent
        // along this axis of the soles the plan has on the ground, each turned by its heading.
        let support = |p: &capstep_msg::PatternPlan, lo: bool| {
            let mut v = f64::NAN;
            for side in 0..2 {
                if p.contact[side] {
                    let c = p.feet[side][a];
                    let extent = capstep_common::plane::outer_box(half, p.feet_yaw[side])[a];
                    let e = if lo { c - extent } else { c + extent };
                    v = if v.is_nan() {
                        e
                    } else if lo {
                        v.min(e)
                    } else {
                        v.max(e)
                    };
                }
            }
            v
        };
        let plan_pts = |f: &dyn Fn(&capstep_msg::PatternPlan) -> f64| -> Vec<(f64, f64)> {
            plans.iter().map(|p| (t(p.header.tick), f(p))).collect()
        };
        let pts = |f: &dyn Fn(&capstep_msg::SimTruth) -> f64| -> Vec<(f64, f64)> {
            truth
                .iter()
                .enumerate()
                .filter(|(k, _)| every(*k))
                .map(|(_, m)| (t(m.header.tick), f(m)))
                .collect()
        };
        let grey = RGBColor(150, 150, 150);
        let zmp = plan_pts(&|p| p.zmp_des[a]);
        out.push(chart(
            &dir.join(format!("zmp_{axis}.png")),
            &format!("Desired ZMP and support polygon, {axis}"),
            &format!("{} (m)", axis.to_uppercase()),
            &[
                Line {
                    label: "support polygon (planned feet)",
                    color: grey,
                    width: 1,
                    points: plan_pts(&|p| support(p, true)),
                },
                Line {
                    label: "",
                    color: grey,
                    width: 1,
                    points: plan_pts(&|p| support(p, false)),
                },
                Line {
                    label: "desired ZMP",
                    color: RED,
                    width: 2,
                    points: zmp,
                },
            ],
        )?);
        out.push(chart(
            &dir.join(format!("feet_com_{axis}.png")),
            &format!("Feet and CoM, {axis}"),
            &format!("{} (m)", axis.to_uppercase()),
            &[
                Line {
                    label: "right foot",
                    color: BLUE,
                    width: 2,
                    points: pts(&|m| sole(m, 0)),
                },
                Line {
                    label: "left foot",
                    color: RGBColor(0, 150, 0),
                    width: 2,
                    points: pts(&|m| sole(m, 1)),
                },
                Line {
                    label: "CoM",
                    color: RED,
                    width: 2,
                    points: pts(&|m| m.com[a]),
                },
            ],
        )?);
        let mid = |m: &capstep_msg::SimTruth| 0.5 * (sole(m, 0) + sole(m, 1));
        let by_tick: std::collections::HashMap<u64, f64> =
            truth.iter().map(|m| (m.header.tick, mid(m))).collect();
        let est: Vec<(f64, f64)> = estimates
            .iter()
            .enumerate()
            .filter(|(k, _)| every(*k))
            .filter_map(|(_, e)| {
                by_tick
                    .get(&e.header.tick)
                    .map(|m| (t(e.header.tick), e.cp[a] - m))
            })
            .collect();
        out.push(chart(
            &dir.join(format!("cp_{axis}.png")),
            &format!("Capture point from the soles' mid-point, {axis}"),
            &format!("{} (m)", axis.to_uppercase()),
            &[
                Line {
                    label: "true",
                    color: BLACK,
                    width: 2,
                    points: pts(&|m| m.com[a] + m.com_velocity[a] / omega - mid(m)),
                },
                Line {
                    label: "estimated",
                    color: RED,
                    width: 1,
                    points: est,
                },
                Line {
                    label: "CP error the MPC acted on (eq. 19, filtered)",
                    color: BLUE,
                    width: 1,
                    points: plan_pts(&|p| p.cp_error[a]),
                },
            ],
        )?);
    }
    out.push(top_view(&dir.join("top_view.png"), truth, plans, half)?);
    Ok(out)
}

/// The walk seen from above, on equal axes: each sole where the plans put it down, turned by its
/// heading; the true CoM's path; the desired ZMP.
fn top_view(
    path: &Path,
    truth: &[capstep_msg::SimTruth],
    plans: &[capstep_msg::PatternPlan],
    half: [f64; 2],
) -> Result<PathBuf, ReportError> {
    register_font();
    let err = |e: String| ReportError::Plot {
        path: path.to_path_buf(),
        message: e,
    };
    // A sole's outline at each touchdown of the plans (and where each foot stands at first).
    let mut soles: Vec<(usize, Vec<(f64, f64)>)> = Vec::new();
    let mut down = [false; 2];
    for p in plans {
        for side in 0..2 {
            if p.contact[side] && !down[side] {
                let (sin, cos) = p.feet_yaw[side].sin_cos();
                let [x, y] = [p.feet[side][0], p.feet[side][1]];
                let corner = |u: f64, v: f64| (x + cos * u - sin * v, y + sin * u + cos * v);
                let [a, b] = half;
                soles.push((
                    side,
                    vec![
                        corner(a, b),
                        corner(-a, b),
                        corner(-a, -b),
                        corner(a, -b),
                        corner(a, b),
                    ],
                ));
            }
            down[side] = p.contact[side];
        }
    }
    let com: Vec<(f64, f64)> = truth
        .iter()
        .step_by(10)
        .map(|m| (m.com[0], m.com[1]))
        .collect();
    let zmp: Vec<(f64, f64)> = plans
        .iter()
        .map(|p| (p.zmp_des[0], p.zmp_des[1]))
        .filter(|p| p.0.is_finite() && p.1.is_finite())
        .collect();
    let (mut x0, mut x1, mut y0, mut y1) = (-0.3f64, 0.3f64, -0.3f64, 0.3f64);
    for &(x, y) in soles.iter().flat_map(|(_, c)| c).chain(&com) {
        if x.is_finite() && y.is_finite() {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    // Equal scales: both ranges as wide as the wider, about their centres.
    let span = 1.1 * (x1 - x0).max(y1 - y0);
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let root = BitMapBackend::new(path, (900, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let mut c = ChartBuilder::on(&root)
        .caption(
            "From above: soles (left green, right blue), CoM and desired ZMP",
            ("sans-serif", 24),
        )
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(70)
        .build_cartesian_2d(
            (cx - 0.5 * span)..(cx + 0.5 * span),
            (cy - 0.5 * span)..(cy + 0.5 * span),
        )
        .map_err(|e| err(e.to_string()))?;
    c.configure_mesh()
        .x_desc("X (m)")
        .y_desc("Y (m)")
        .label_style(("sans-serif", 16))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(|e| err(e.to_string()))?;
    let green = RGBColor(0, 150, 0);
    for (side, outline) in &soles {
        let color = if *side == 0 { green } else { BLUE };
        c.draw_series(std::iter::once(PathElement::new(
            outline.clone(),
            color.stroke_width(1),
        )))
        .map_err(|e| err(e.to_string()))?;
    }
    let lines = [
        Line {
            label: "desired ZMP",
            color: RED,
            width: 1,
            points: zmp,
        },
        Line {
            label: "CoM (true)",
            color: BLACK,
            width: 2,
            points: com,
        },
    ];
    draw_lines(&mut c, &lines).map_err(err)?;
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(path.to_path_buf())
}
