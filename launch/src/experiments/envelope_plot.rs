//! The push envelope at a glance: a polar plot of the impulse recovered per direction against the
//! capturability bound, and a direction x phase heat map of each cell's share of the bound.

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use crate::experiments::envelope::{Envelope, Variant};
use crate::runs::output::ReportError;
use crate::runs::plot::{Line, draw_lines, register_font};

/// Writes `polar-V.png` (with three directions or more) and `heat_map-V.png` of the named
/// envelopes of the variant `V` into `dir`; returns the files.
///
/// # Errors
/// A plot could not be drawn or written.
pub fn plot_envelopes(
    envelopes: &[(&str, &Envelope)],
    variant: Variant,
    dir: &Path,
) -> Result<Vec<PathBuf>, ReportError> {
    register_font();
    let mut files = Vec::new();
    let v = variant.name();
    let polar_png = dir.join(format!("polar-{v}.png"));
    if envelopes.len() >= 3 {
        files.push(polar(envelopes, v, &polar_png)?);
    }
    if !envelopes.is_empty() {
        files.push(heat_map(
            envelopes,
            v,
            &dir.join(format!("heat_map-{v}.png")),
        )?);
    }
    Ok(files)
}

fn plot_err(path: &Path, e: impl std::fmt::Display) -> ReportError {
    ReportError::Plot {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// The smallest and largest of `v`.
fn range(v: impl Iterator<Item = f64>) -> (f64, f64) {
    v.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
        (lo.min(x), hi.max(x))
    })
}

/// Per direction, the impulse recovered at the weakest and at the strongest phase and the
/// smallest bound over the phases, as closed polygons in the plane of the push (x forward, y
/// left).
fn polar(
    envelopes: &[(&str, &Envelope)],
    variant: &str,
    path: &Path,
) -> Result<PathBuf, ReportError> {
    let err = |e: String| plot_err(path, e);
    // Counter-clockwise from forward, so that the polygons close round the origin.
    let mut sorted: Vec<&Envelope> = envelopes.iter().map(|(_, e)| *e).collect();
    let angle = |e: &Envelope| e.sweep.direction[1].atan2(e.sweep.direction[0]);
    sorted.sort_by(|a, b| angle(a).total_cmp(&angle(b)));
    let ring = |value: &dyn Fn(&Envelope) -> f64| -> Vec<(f64, f64)> {
        let mut p: Vec<(f64, f64)> = sorted
            .iter()
            .map(|e| {
                let r = value(e);
                (r * e.sweep.direction[0], r * e.sweep.direction[1])
            })
            .collect();
        if let Some(&first) = p.first() {
            p.push(first);
        }
        p
    };
    let weakest = ring(&|e| range(e.recovered_ns.iter().copied()).0);
    let strongest = ring(&|e| range(e.recovered_ns.iter().copied()).1);
    let bounds: Vec<Option<f64>> = sorted
        .iter()
        .map(|e| {
            e.bound_ns
                .iter()
                .copied()
                .collect::<Option<Vec<f64>>>()
                .map(|b| range(b.into_iter()).0)
        })
        .collect();
    let bound = bounds
        .iter()
        .all(Option::is_some)
        .then(|| ring(&|e| range(e.bound_ns.iter().map(|b| b.unwrap_or(0.0))).0));
    let reach = strongest
        .iter()
        .chain(bound.iter().flatten())
        .fold(1.0_f64, |m, (x, y)| m.max(x.abs()).max(y.abs()))
        * 1.1;
    let root = BitMapBackend::new(path, (900, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let mut c = ChartBuilder::on(&root)
        .caption(
            format!("Largest push recovered per direction [N s], {variant} (x forward, y left)"),
            ("sans-serif", 22),
        )
        .margin(20)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(-reach..reach, -reach..reach)
        .map_err(|e| err(e.to_string()))?;
    c.configure_mesh()
        .x_desc("impulse forward [N s]")
        .y_desc("impulse to the left [N s]")
        .draw()
        .map_err(|e| err(e.to_string()))?;
    let mut lines = vec![
        Line {
            label: "recovered, weakest phase",
            color: RGBColor(200, 30, 30),
            width: 3,
            points: weakest,
        },
        Line {
            label: "recovered, strongest phase",
            color: RGBColor(30, 30, 200),
            width: 3,
            points: strongest,
        },
    ];
    if let Some(points) = bound {
        lines.push(Line {
            label: "capturability bound, smallest over the phases",
            color: RGBColor(120, 120, 120),
            width: 3,
            points,
        });
    }
    draw_lines(&mut c, &lines).map_err(err)?;
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(path.to_path_buf())
}

/// One row per direction, one column per push start: the impulse recovered, on a colour from red
/// (none of the bound) to green (all of it); grey where there is no bound.
fn heat_map(
    envelopes: &[(&str, &Envelope)],
    variant: &str,
    path: &Path,
) -> Result<PathBuf, ReportError> {
    let err = |e: String| plot_err(path, e);
    let starts = envelopes.first().map_or(0, |(_, e)| e.sweep.starts_s.len());
    let (cell_w, cell_h, left, top) = (90i32, 44i32, 170i32, 70i32);
    let width = (left + cell_w * starts as i32 + 20) as u32;
    let height = (top + cell_h * envelopes.len() as i32 + 20) as u32;
    let root = BitMapBackend::new(path, (width, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let font = ("sans-serif", 16).into_font();
    root.draw(&Text::new(
        format!("Largest push recovered [N s], {variant}, coloured by its share of the capturability bound"),
        (10, 10),
        ("sans-serif", 18).into_font(),
    ))
    .map_err(|e| err(e.to_string()))?;
    if let Some((_, e)) = envelopes.first() {
        for (j, t) in e.sweep.starts_s.iter().enumerate() {
            let x = left + cell_w * j as i32 + 20;
            root.draw(&Text::new(format!("{t:.2} s"), (x, top - 24), font.clone()))
                .map_err(|e| err(e.to_string()))?;
        }
    }
    for (i, (name, e)) in envelopes.iter().enumerate() {
        let y = top + cell_h * i as i32;
        root.draw(&Text::new(name.to_string(), (10, y + 14), font.clone()))
            .map_err(|e| err(e.to_string()))?;
        for (j, &v) in e.recovered_ns.iter().enumerate() {
            let x = left + cell_w * j as i32;
            let bound = e.bound_ns.get(j).copied().flatten();
            let color = match bound {
                Some(b) => {
                    let share = (v / b.max(1e-9)).clamp(0.0, 1.0);
                    RGBColor(
                        (230.0 * (1.0 - share) + 40.0 * share) as u8,
                        (60.0 * (1.0 - share) + 190.0 * share) as u8,
                        60,
                    )
                }
                None => RGBColor(190, 190, 190),
            };
            root.draw(&Rectangle::new(
                [(x, y), (x + cell_w - 2, y + cell_h - 2)],
                color.filled(),
            ))
            .map_err(|e| err(e.to_string()))?;
            let text = bound.map_or(format!("{v:.1}"), |b| {
                format!("{v:.1} ({:.0}%)", 100.0 * v / b.max(1e-9))
            });
            root.draw(&Text::new(text, (x + 5, y + 13), font.clone()))
                .map_err(|e| err(e.to_string()))?;
        }
    }
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(path.to_path_buf())
}
