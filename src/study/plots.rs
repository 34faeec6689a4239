//! PNG plots of one simulated (or logged) day, in the style of the paper's figures: pH and
//! setpoint, the CO2 flows of the controllers, irradiance and dilution, and the reward.
//!
//! The input is plain recorded data ([`ControllerTrace`]), so any caller that logged ticks (the
//! study, a daemon demo) can draw the same figures; [`trace_of_first_day`] makes one from the
//! closed-loop runner's ticks. Drawing uses `plotters`' bitmap backend with the DejaVu Sans Mono
//! font compiled into the binary (`assets/fonts/`), so no system font or library is needed.
//!
//! Invariants: [`write_day_plots`] writes exactly the files it returns, each a PNG of
//! [`PLOT_SIZE_PX`]; the disturbance plot shows the first trace's irradiance and dilution (with
//! common random numbers every controller of a study sees the same).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};

use crate::closed_loop::SimTick;

/// Width and height of every plot, pixels.
pub const PLOT_SIZE_PX: (u32, u32) = (1200, 480);

/// The font every label is drawn with (DejaVu Sans Mono; licence beside the file).
const FONT_BYTES: &[u8] = include_bytes!("../../assets/fonts/DejaVuSansMono.ttf");

/// The family name the font is registered under.
const FONT_FAMILY: &str = "sans-serif";

/// One tick of a recorded day.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TracePoint {
    /// Local time of day, hours since local midnight of the plotted day.
    pub local_time_h: f64,
    /// The measured pH (NaN when invalid).
    pub measured_ph: f64,
    /// The model's true pH at the controlled point (NaN for plant logs).
    pub true_ph: f64,
    /// The setpoint, pH.
    pub setpoint_ph: f64,
    /// The CO2 flow setpoint written, L/min.
    pub co2_setpoint_l_min: f64,
    /// Irradiance, W/m².
    pub irradiance_w_m2: f64,
    /// Dilution flow, L/min.
    pub dilution_flow_l_min: f64,
    /// The reward of the tick (NaN when none).
    pub reward: f64,
    /// Whether the controller was active.
    pub active: bool,
}

/// One controller's recorded day.
#[derive(Clone, Debug, PartialEq)]
pub struct ControllerTrace {
    /// The controller's name, used in legends.
    pub controller: String,
    /// Its ticks, in time order.
    pub points: Vec<TracePoint>,
}

/// Why the plots could not be written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// Nothing to draw.
    #[error("plots: no trace has points")]
    Empty,
    /// The output directory could not be created.
    #[error("plots: create directory {path}: {message}")]
    Directory {
        /// The directory.
        path: PathBuf,
        /// The I/O error.
        message: String,
    },
    /// Drawing or encoding a plot failed.
    #[error("plots: draw {path}: {message}")]
    Draw {
        /// The file.
        path: PathBuf,
        /// What failed.
        message: String,
    },
}

/// The first local day of `ticks` (from the first tick up to the first local midnight) as a
/// trace named `controller`, against `setpoint_ph`.
pub fn trace_of_first_day(
    controller: &str,
    ticks: &[SimTick],
    setpoint_ph: f64,
) -> ControllerTrace {
    let mut points = Vec::new();
    let mut previous_s = f64::NEG_INFINITY;
    for t in ticks {
        let s = t.time.local_seconds_of_day();
        if s < previous_s {
            break;
        }
        previous_s = s;
        let d = &t.decision;
        let o = &d.observation;
        points.push(TracePoint {
            local_time_h: s / 3600.0,
            measured_ph: t.measured_ph,
            true_ph: t.true_ph_s2,
            setpoint_ph,
            co2_setpoint_l_min: d.co2_setpoint_l_min,
            irradiance_w_m2: o.irradiance_w_m2(),
            dilution_flow_l_min: o.0[3],
            reward: d.reward.unwrap_or(f64::NAN),
            active: d.active,
        });
    }
    ControllerTrace {
        controller: controller.to_owned(),
        points,
    }
}

fn font() -> &'static str {
    static REGISTERED: OnceLock<()> = OnceLock::new();
    REGISTERED.get_or_init(|| {
        // The font is compiled in and known to parse (tested); a failure only loses labels.
        let _ = register_font(FONT_FAMILY, FontStyle::Normal, FONT_BYTES);
    });
    FONT_FAMILY
}

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];

/// One line of a chart.
struct Series {
    label: String,
    color: RGBColor,
    values: Vec<(f64, f64)>,
}

fn series(label: String, color: RGBColor, values: Vec<(f64, f64)>) -> Series {
    Series {
        label,
        color,
        values: values.into_iter().filter(|(_, y)| y.is_finite()).collect(),
    }
}

fn range_of(all: &[Series], pad_fraction: f64) -> (f64, f64) {
    let (lo, hi) = all
        .iter()
        .flat_map(|s| s.values.iter().map(|(_, y)| *y))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), y| {
            (lo.min(y), hi.max(y))
        });
    if !lo.is_finite() || !hi.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * pad_fraction).max(1e-3);
    (lo - pad, hi + pad)
}

fn draw_chart(path: &Path, title: &str, y_label: &str, all: &[Series]) -> Result<(), PlotError> {
    draw_chart_over(path, title, (0.0, 24.0, "local time (h)"), y_label, all)
}

fn draw_chart_over(
    path: &Path,
    title: &str,
    (x_lo, x_hi, x_label): (f64, f64, &str),
    y_label: &str,
    all: &[Series],
) -> Result<(), PlotError> {
    let draw_error = |e: &dyn std::fmt::Display| PlotError::Draw {
        path: path.to_owned(),
        message: e.to_string(),
    };
    let family = font();
    let root = BitMapBackend::new(path, PLOT_SIZE_PX).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_error(&e))?;
    let (y_lo, y_hi) = range_of(all, 0.05);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (family, 22))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(70)
        .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)
        .map_err(|e| draw_error(&e))?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .x_labels(13)
        .label_style((family, 14))
        .axis_desc_style((family, 16))
        .draw()
        .map_err(|e| draw_error(&e))?;
    for s in all {
        let color = s.color;
        chart
            .draw_series(LineSeries::new(
                s.values.iter().copied(),
                color.stroke_width(2),
            ))
            .map_err(|e| draw_error(&e))?
            .label(s.label.clone())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(3)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((family, 15))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(|e| draw_error(&e))?;
    root.present().map_err(|e| draw_error(&e))?;
    Ok(())
}

fn column(trace: &ControllerTrace, value: fn(&TracePoint) -> f64) -> Vec<(f64, f64)> {
    trace
        .points
        .iter()
        .map(|p| (p.local_time_h, value(p)))
        .collect()
}

/// Writes the day's plots of `traces` into `dir` (created if missing): `ph.png` (each
/// controller's true pH, or measured where no true pH is known, and the setpoint),
/// `co2.png` (each controller's CO2 flow setpoint), `disturbances.png` (irradiance and
/// dilution of the first trace), `reward.png` (each controller's reward on active ticks).
/// Returns the paths written, in that order.
pub fn write_day_plots(dir: &Path, traces: &[ControllerTrace]) -> Result<Vec<PathBuf>, PlotError> {
    let Some(first) = traces.iter().find(|t| !t.points.is_empty()) else {
        return Err(PlotError::Empty);
    };
    std::fs::create_dir_all(dir).map_err(|e| PlotError::Directory {
        path: dir.to_owned(),
        message: e.to_string(),
    })?;
    let colored = |i: usize| PALETTE[i % PALETTE.len()];
    let mut written = Vec::new();

    let mut ph: Vec<Series> = traces
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let value = |p: &TracePoint| {
                if p.true_ph.is_finite() {
                    p.true_ph
                } else {
                    p.measured_ph
                }
            };
            series(t.controller.clone(), colored(i), column(t, value))
        })
        .collect();
    ph.push(series(
        "setpoint".into(),
        BLACK,
        column(first, |p| p.setpoint_ph),
    ));
    let path = dir.join("ph.png");
    draw_chart(&path, "pH at the controlled point", "pH", &ph)?;
    written.push(path);

    let co2: Vec<Series> = traces
        .iter()
        .enumerate()
        .map(|(i, t)| {
            series(
                t.controller.clone(),
                colored(i),
                column(t, |p| p.co2_setpoint_l_min),
            )
        })
        .collect();
    let path = dir.join("co2.png");
    draw_chart(&path, "CO2 flow setpoint", "CO2 (L/min)", &co2)?;
    written.push(path);

    let disturbances = [
        series(
            "irradiance (W/m², ÷10)".into(),
            PALETTE[4],
            column(first, |p| p.irradiance_w_m2 / 10.0),
        ),
        series(
            "dilution (L/min)".into(),
            PALETTE[5],
            column(first, |p| p.dilution_flow_l_min),
        ),
    ];
    let path = dir.join("disturbances.png");
    draw_chart(
        &path,
        "Disturbances: irradiance and dilution",
        "W/m² ÷ 10, L/min",
        &disturbances,
    )?;
    written.push(path);

    let rewards: Vec<Series> = traces
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let values = t
                .points
                .iter()
                .filter(|p| p.active)
                .map(|p| (p.local_time_h, p.reward))
                .collect();
            series(t.controller.clone(), colored(i), values)
        })
        .collect();
    let path = dir.join("reward.png");
    draw_chart(
        &path,
        "Reward −ln(e² + 1e−6) on active ticks",
        "reward",
        &rewards,
    )?;
    written.push(path);
    Ok(written)
}

/// One line of a season chart: a row's daily values (day index, value).
pub struct DailySeries {
    /// The row.
    pub label: String,
    /// (day of the season, value).
    pub values: Vec<(f64, f64)>,
}

/// Writes one chart of daily values over a season into `path` (its directory created if
/// missing): x the day of the season, one line per series.
pub fn write_daily_chart(
    path: &Path,
    title: &str,
    y_label: &str,
    lines: &[DailySeries],
) -> Result<PathBuf, PlotError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| PlotError::Directory {
            path: dir.to_owned(),
            message: e.to_string(),
        })?;
    }
    let all: Vec<Series> = lines
        .iter()
        .enumerate()
        .map(|(k, l)| {
            series(
                l.label.clone(),
                PALETTE[k % PALETTE.len()],
                l.values.clone(),
            )
        })
        .collect();
    let days = lines
        .iter()
        .flat_map(|l| l.values.iter().map(|(x, _)| *x))
        .fold(1.0_f64, f64::max);
    draw_chart_over(path, title, (0.0, days, "day of the season"), y_label, &all)?;
    Ok(path.to_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trace(name: &str, offset: f64) -> ControllerTrace {
        let points = (0..8640)
            .map(|k| {
                let h = k as f64 * 10.0 / 3600.0;
                let active = (8.0..18.0).contains(&h);
                TracePoint {
                    local_time_h: h,
                    measured_ph: 8.0 + offset + 0.1 * (h / 3.0).sin(),
                    true_ph: if k % 2 == 0 { f64::NAN } else { 8.0 + offset },
                    setpoint_ph: 8.0,
                    co2_setpoint_l_min: if active { 3.0 + offset } else { 0.0 },
                    irradiance_w_m2: (800.0 * ((h - 6.0) / 12.0 * std::f64::consts::PI).sin())
                        .max(0.0),
                    dilution_flow_l_min: if (10.0..10.5).contains(&h) { 35.0 } else { 0.0 },
                    reward: 5.0,
                    active,
                }
            })
            .collect();
        ControllerTrace {
            controller: name.into(),
            points,
        }
    }

    #[test]
    fn the_four_plots_are_written_as_png_files() {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let out = dir.path().join("plots");
        let traces = [trace("pid", 0.0), trace("rl-ft", 0.02)];
        let written = write_day_plots(&out, &traces).unwrap_or_else(|e| panic!("{e}"));
        let names: Vec<String> = written
            .iter()
            .filter_map(|p| p.file_name())
            .map(|n| n.to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            ["ph.png", "co2.png", "disturbances.png", "reward.png"]
        );
        for path in &written {
            let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}", path.display());
            assert!(
                bytes.len() > 5_000,
                "{} has {} bytes",
                path.display(),
                bytes.len()
            );
        }
    }

    #[test]
    fn nothing_to_draw_is_an_error_and_the_font_parses() {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let empty = ControllerTrace {
            controller: "pid".into(),
            points: Vec::new(),
        };
        assert!(matches!(
            write_day_plots(dir.path(), &[empty]),
            Err(PlotError::Empty)
        ));
        assert!(register_font("test-family", FontStyle::Normal, FONT_BYTES).is_ok());
    }
}
