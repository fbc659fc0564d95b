//! Figures with plotters: SVG, or PNG when the file name ends in `.png` (the text is drawn with
//! DejaVu Sans compiled into the binary — `assets/DejaVuSans.ttf`, Bitstream Vera licence in
//! `assets/DejaVuSans-LICENSE.txt` — so no system fonts are needed).
//!
//! * [`line_figure`]: lines with confidence bands or error bars (learning curves, sweeps, LCFs);
//! * [`learning_curves`] / [`sweep_figures`]: the figures `study collect` writes;
//! * [`trajectory`]: a map like the paper's Fig. 2 from an action file;
//! * [`lcf_figure`]: the learned φ / χ (θ) of every agent over training, from a run's log.

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};

use super::stats::{CellStat, CurvePoint, Protocol};
use super::study::StudyFile;
use super::StudyError;
use crate::sim::replay::ActionFile;
use crate::sim::road::Router;
use crate::sim::Env;

static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

fn font() {
    REGISTER.call_once(|| {
        // The font is a valid TTF compiled in; registering it cannot fail at run time.
        let _ = register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// Distinct line colours (Okabe–Ito, colour-blind safe), then the plotters palette.
fn colour(i: usize) -> RGBColor {
    const C: [RGBColor; 8] = [
        RGBColor(0, 114, 178),
        RGBColor(213, 94, 0),
        RGBColor(0, 158, 115),
        RGBColor(204, 121, 167),
        RGBColor(230, 159, 0),
        RGBColor(86, 180, 233),
        RGBColor(0, 0, 0),
        RGBColor(240, 228, 66),
    ];
    if i < C.len() {
        C[i]
    } else {
        let c = Palette99::pick(i).to_rgba();
        RGBColor(c.0, c.1, c.2)
    }
}

/// One line of a [`LineFigure`]: points `(x, y)` and optionally an interval `(low, high)` per
/// point.
#[derive(Debug, Clone, PartialEq)]
pub struct Line {
    /// Legend label.
    pub label: String,
    /// `(x, y)`.
    pub points: Vec<(f64, f64)>,
    /// `(low, high)` per point, drawn as a band or as error bars.
    pub interval: Option<Vec<(f64, f64)>>,
}

/// A line chart.
#[derive(Debug, Clone, PartialEq)]
pub struct LineFigure {
    /// Caption.
    pub title: String,
    /// x-axis description with unit.
    pub x_label: String,
    /// y-axis description with unit.
    pub y_label: String,
    /// Lines.
    pub lines: Vec<Line>,
    /// Intervals as error bars with markers (sweeps) instead of shaded bands (curves).
    pub error_bars: bool,
}

fn plot_err(path: &Path) -> impl Fn(String) -> StudyError + '_ {
    move |message| StudyError::Plot {
        path: path.to_path_buf(),
        message,
    }
}

fn s<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// Renders with the SVG or the bitmap backend by file extension.
macro_rules! render {
    ($path:expr, $size:expr, $draw:expr) => {{
        let path: &Path = $path;
        font();
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(super::io_err(parent))?;
        }
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("svg") => {
                let root = SVGBackend::new(path, $size).into_drawing_area();
                ($draw)(&root).map_err(plot_err(path))?;
                root.present().map_err(|e| plot_err(path)(s(e)))?;
            }
            Some("png") => {
                let root = BitMapBackend::new(path, $size).into_drawing_area();
                ($draw)(&root).map_err(plot_err(path))?;
                root.present().map_err(|e| plot_err(path)(s(e)))?;
            }
            _ => {
                return Err(StudyError::Plot {
                    path: path.to_path_buf(),
                    message: "the file name must end in .svg or .png".into(),
                })
            }
        }
        Ok(())
    }};
}

fn bounds(fig: &LineFigure) -> (f64, f64, f64, f64) {
    let mut xs = Vec::new();
    let mut ys = Vec::new();
    for l in &fig.lines {
        for (i, &(x, y)) in l.points.iter().enumerate() {
            xs.push(x);
            ys.push(y);
            if let Some((lo, hi)) = l.interval.as_ref().and_then(|v| v.get(i)) {
                ys.push(*lo);
                ys.push(*hi);
            }
        }
    }
    let fin = |v: &[f64]| -> (f64, f64) {
        let f: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
        if f.is_empty() {
            return (0.0, 1.0);
        }
        let lo = f.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = f.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if hi - lo < 1e-12 {
            (lo - 0.5, hi + 0.5)
        } else {
            (lo, hi)
        }
    };
    let (x0, x1) = fin(&xs);
    let (y0, y1) = fin(&ys);
    let py = (y1 - y0) * 0.08;
    let px = (x1 - x0) * 0.03;
    (x0 - px, x1 + px, y0 - py, y1 + py)
}

/// Width of the legend column to the right of every chart, pixels (at least: a line chart's
/// widens to its longest label, [`legend_width`]).
const LEGEND_W: u32 = 200;

/// The legend column wide enough for every label at the legend's font (the key takes 38 px, a
/// margin 12 px), and never narrower than [`LEGEND_W`].
fn legend_width<'a>(labels: impl Iterator<Item = &'a str>) -> u32 {
    font();
    let style = ("sans-serif", 14).into_font();
    labels
        .map(|l| {
            style
                .box_size(l)
                .map_or(8 * l.chars().count() as u32, |(w, _)| w)
        })
        .map(|w| 38 + w + 12)
        .fold(LEGEND_W, u32::max)
}

/// How a legend entry is drawn.
enum Key {
    /// A line of this width (0: a hollow square, the start marker).
    Line(u32),
    /// A filled dot.
    Dot,
}

/// Draws a legend in its own column (so it never hides data): a key and a label per entry.
fn side_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[(String, RGBColor, Key)],
) -> Result<(), String> {
    let style = ("sans-serif", 14).into_font().color(&BLACK);
    for (i, (label, c, key)) in entries.iter().enumerate() {
        let y = 60 + 24 * i as i32;
        match key {
            Key::Line(0) => area
                .draw(&Rectangle::new(
                    [(12, y - 6), (24, y + 6)],
                    c.stroke_width(2),
                ))
                .map_err(s)?,
            Key::Line(w) => area
                .draw(&PathElement::new(vec![(6, y), (30, y)], c.stroke_width(*w)))
                .map_err(s)?,
            Key::Dot => area.draw(&Circle::new((18, y), 4, c.filled())).map_err(s)?,
        }
        area.draw(&Text::new(label.clone(), (38, y - 8), style.clone()))
            .map_err(s)?;
    }
    Ok(())
}

/// An x tick: whole numbers without a decimal point, thousands and millions shortened
/// (`250k`, `1M`, `1.5M`), anything else with up to 3 significant decimals.
fn tick_label(x: f64) -> String {
    let whole = x.round();
    if (x - whole).abs() > 1e-9 * x.abs().max(1.0) {
        let t = format!("{x:.3}");
        return t.trim_end_matches('0').trim_end_matches('.').to_string();
    }
    let a = whole.abs();
    let short = |v: f64, unit: &str| {
        let t = format!("{v:.2}");
        format!("{}{unit}", t.trim_end_matches('0').trim_end_matches('.'))
    };
    if a >= 1e6 {
        short(whole / 1e6, "M")
    } else if a >= 1e4 {
        short(whole / 1e3, "k")
    } else {
        format!("{whole:.0}")
    }
}

fn draw_lines<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    fig: &LineFigure,
    legend_w: u32,
) -> Result<(), String> {
    root.fill(&WHITE).map_err(s)?;
    let (w, _) = root.dim_in_pixel();
    let (plot, side) = root.split_horizontally(w.saturating_sub(legend_w));
    let (x0, x1, y0, y1) = bounds(fig);
    let mut chart = ChartBuilder::on(&plot)
        .caption(&fig.title, ("sans-serif", 22))
        .margin(14)
        .x_label_area_size(48)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(s)?;
    chart
        .configure_mesh()
        .x_desc(&fig.x_label)
        .y_desc(&fig.y_label)
        .x_label_formatter(&|x| tick_label(*x))
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(s)?;
    for (i, l) in fig.lines.iter().enumerate() {
        let c = colour(i);
        if let Some(iv) = &l.interval {
            if fig.error_bars {
                chart
                    .draw_series(
                        l.points
                            .iter()
                            .zip(iv)
                            .filter(|(_, (a, b))| a.is_finite() && b.is_finite())
                            .map(|(&(x, _), &(lo, hi))| {
                                PathElement::new(vec![(x, lo), (x, hi)], c.stroke_width(2))
                            }),
                    )
                    .map_err(s)?;
            } else {
                let mut poly: Vec<(f64, f64)> = l
                    .points
                    .iter()
                    .zip(iv)
                    .map(|(&(x, _), &(_, hi))| (x, hi))
                    .collect();
                poly.extend(
                    l.points
                        .iter()
                        .zip(iv)
                        .rev()
                        .map(|(&(x, _), &(lo, _))| (x, lo)),
                );
                if poly.iter().all(|p| p.1.is_finite()) {
                    chart
                        .draw_series(std::iter::once(Polygon::new(poly, c.mix(0.18).filled())))
                        .map_err(s)?;
                }
            }
        }
        chart
            .draw_series(LineSeries::new(l.points.iter().copied(), c.stroke_width(2)))
            .map_err(s)?;
        if fig.error_bars || l.points.len() <= 12 {
            chart
                .draw_series(l.points.iter().map(|&p| Circle::new(p, 4, c.filled())))
                .map_err(s)?;
        }
    }
    let entries: Vec<(String, RGBColor, Key)> = fig
        .lines
        .iter()
        .enumerate()
        .map(|(i, l)| (l.label.clone(), colour(i), Key::Line(3)))
        .collect();
    side_legend(&side, &entries)
}

/// Draws a line chart into `path` (`.svg` or `.png`, a 900 × 560 chart and the legend column
/// beside it, as wide as its longest label needs).
///
/// # Errors
/// [`StudyError::Plot`] for another extension or a backend error.
pub fn line_figure(path: &Path, fig: &LineFigure) -> Result<(), StudyError> {
    let lw = legend_width(fig.lines.iter().map(|l| l.label.as_str()));
    render!(path, (900 + lw, 560), |root: &_| draw_lines(root, fig, lw))
}

/// The axis label of a metric.
pub fn metric_label(metric: &str) -> &'static str {
    match metric {
        "psi" => "data collection ratio ψ",
        "sigma" => "data loss ratio σ",
        "xi" => "energy consumption ratio ξ",
        "kappa" => "fairness κ",
        _ => "efficiency λ",
    }
}

/// The axis label of a swept parameter, with unit.
pub fn parameter_label(p: &str) -> &'static str {
    match p {
        "num_uv" => "number of UAVs = number of UGVs",
        "num_uav" => "number of UAVs",
        "num_ugv" => "number of UGVs",
        "num_subchannel" => "number of subchannels",
        "uav_height" => "UAV height (m)",
        "sinr_threshold" => "SINR threshold (linear)",
        _ => "neighbour range (fraction of the shorter campus side)",
    }
}

fn file_safe(t: &str) -> String {
    t.replace(['/', ' '], "_")
}

/// Half-width of the moving window the learning curves are drawn with: a curve of `n` points
/// (the steps at which every seed logged an episode) is averaged over `2·(n / 100) + 1` of them
/// — 7 points, ≈ 22k transitions, for the ≈ 310 points of a 1M-transition `hi-madrl` cell; none
/// below 100 points. The title states the window; `curves.csv` keeps every point
/// unsmoothed, the window only makes the trend readable through the episodes' noise.
fn curve_half_window(n: usize) -> usize {
    n / 100
}

/// The centred moving mean of `v` over `2·half + 1` points, the window cut at the ends (so
/// the first and last points average fewer); non-finite values are left out of every window.
fn centred_mean(v: &[f64], half: usize) -> Vec<f64> {
    (0..v.len())
        .map(|i| {
            let w = &v[i.saturating_sub(half)..(i + half + 1).min(v.len())];
            let (sum, n) = w
                .iter()
                .filter(|x| x.is_finite())
                .fold((0.0, 0usize), |(s, n), &x| (s + x, n + 1));
            if n == 0 {
                f64::NAN
            } else {
                sum / n as f64
            }
        })
        .collect()
}

/// One learning-curve figure per task: IQM of the training λ against transitions, one line per
/// method with its 95 % band. Returns the files written (`curve-<task>.{svg,png}`).
///
/// # Errors
/// As [`line_figure`].
pub fn learning_curves(points: &[CurvePoint], dir: &Path) -> Result<Vec<PathBuf>, StudyError> {
    let mut tasks: Vec<&str> = Vec::new();
    let mut methods: Vec<&str> = Vec::new();
    for p in points {
        if !tasks.contains(&p.task.as_str()) {
            tasks.push(&p.task);
        }
        if !methods.contains(&p.method.as_str()) {
            methods.push(&p.method);
        }
    }
    let mut out = Vec::new();
    for t in tasks {
        let mut span_max = 0.0f64;
        let lines: Vec<Line> = methods
            .iter()
            .filter_map(|m| {
                let pts: Vec<&CurvePoint> = points
                    .iter()
                    .filter(|p| p.task == t && p.method == *m)
                    .collect();
                (!pts.is_empty()).then(|| {
                    let half = curve_half_window(pts.len());
                    if let (Some(a), Some(b)) = (pts.first(), pts.last()) {
                        let spacing = (b.steps - a.steps) as f64 / (pts.len() - 1).max(1) as f64;
                        span_max = span_max.max(spacing * (2 * half + 1) as f64);
                    }
                    let iqm: Vec<f64> = pts.iter().map(|p| p.iqm).collect();
                    let lo: Vec<f64> = pts.iter().map(|p| p.ci_low).collect();
                    let hi: Vec<f64> = pts.iter().map(|p| p.ci_high).collect();
                    let (iqm, lo, hi) = (
                        centred_mean(&iqm, half),
                        centred_mean(&lo, half),
                        centred_mean(&hi, half),
                    );
                    Line {
                        label: format!("{m} (n = {})", pts[0].n),
                        points: pts.iter().map(|p| p.steps as f64).zip(iqm).collect(),
                        interval: Some(lo.into_iter().zip(hi).collect()),
                    }
                })
            })
            .collect();
        let smoothing = if lines.iter().any(|l| curve_half_window(l.points.len()) > 0) {
            format!(
                " (moving mean over ≈ {} transitions)",
                tick_label((span_max / 1e3).round() * 1e3)
            )
        } else {
            String::new()
        };
        let fig = LineFigure {
            title: format!("Training efficiency on {t}{smoothing}"),
            x_label: "transitions".into(),
            y_label: "training λ (IQM over seeds, 95 % band)".into(),
            lines,
            error_bars: false,
        };
        for ext in ["svg", "png"] {
            let p = dir.join(format!("curve-{}.{ext}", file_safe(t)));
            line_figure(&p, &fig)?;
            out.push(p);
        }
    }
    Ok(out)
}

/// The sweep figures of a study (one per campus and metric, like one panel of Figs. 3–10):
/// the metric (IQM over seeds of the stochastic-protocol score, 95 % interval) against the swept
/// value, one line per method. Returns the files written.
///
/// # Errors
/// As [`line_figure`].
pub fn sweep_figures(
    study: &StudyFile,
    cells: &[CellStat],
    dir: &Path,
) -> Result<Vec<PathBuf>, StudyError> {
    let Some(sw) = &study.sweep else {
        return Ok(Vec::new());
    };
    let mut out = Vec::new();
    let mut methods: Vec<&str> = Vec::new();
    for c in cells {
        if !methods.contains(&c.method.as_str()) {
            methods.push(&c.method);
        }
    }
    for campus in &study.campuses {
        let campus = campus.to_ascii_lowercase();
        for metric in super::study::MetricSet::NAMES {
            let lines: Vec<Line> = methods
                .iter()
                .filter_map(|m| {
                    let mut pts: Vec<&CellStat> = cells
                        .iter()
                        .filter(|c| {
                            c.method == *m
                                && c.metric == metric
                                && c.protocol == Protocol::Stochastic
                                && c.task.split('/').next() == Some(campus.as_str())
                                && c.sweep_value.is_some()
                        })
                        .collect();
                    pts.sort_by(|a, b| {
                        a.sweep_value
                            .partial_cmp(&b.sweep_value)
                            .unwrap_or(std::cmp::Ordering::Equal)
                    });
                    (!pts.is_empty()).then(|| Line {
                        label: m.to_string(),
                        points: pts
                            .iter()
                            .map(|c| (c.sweep_value.unwrap_or(f64::NAN), c.iqm))
                            .collect(),
                        interval: Some(pts.iter().map(|c| (c.ci_low, c.ci_high)).collect()),
                    })
                })
                .collect();
            if lines.is_empty() {
                continue;
            }
            let fig = LineFigure {
                title: format!("{} on {campus}", metric_label(metric)),
                x_label: parameter_label(&sw.parameter).into(),
                y_label: format!("{} (IQM, 95 % CI)", metric_label(metric)),
                lines,
                error_bars: true,
            };
            for ext in ["svg", "png"] {
                let p = dir.join(format!("sweep-{campus}-{metric}.{ext}"));
                line_figure(&p, &fig)?;
                out.push(p);
            }
        }
    }
    Ok(out)
}

/// Positions of every vehicle at every slot of an episode (start included) and the PoIs'
/// remaining data at the end, from replaying `file` in `env` (reset seed 0, as `agsc replay`).
#[derive(Debug, Clone, PartialEq)]
pub struct Trace {
    /// Per UAV: `(x, y)` campus metres per slot.
    pub uavs: Vec<Vec<[f64; 2]>>,
    /// Per UGV: the road polyline driven (campus metres).
    pub ugvs: Vec<Vec<[f64; 2]>>,
    /// PoIs: `(x, y, remaining / initial data)`.
    pub pois: Vec<[f64; 3]>,
}

/// Replays `file` and records the [`Trace`]. UGV moves between grid nodes are drawn along the
/// shortest road path (the reference profile moves a UGV to the chosen node within the slot).
///
/// # Errors
/// An action the environment refuses.
pub fn trace(env: &mut Env, file: &ActionFile) -> Result<Trace, StudyError> {
    env.reset(0);
    let sc = *env.scenario();
    let campus = env.campus().clone();
    let mut router = Router::new(&campus.graph, &campus.frame);
    let mut uavs: Vec<Vec<[f64; 2]>> = env.uavs().iter().map(|v| vec![[v.x, v.y]]).collect();
    let mut ugvs: Vec<Vec<[f64; 2]>> = env.ugvs().iter().map(|v| vec![[v.x, v.y]]).collect();
    for row in &file.rows {
        let before: Vec<usize> = (0..sc.num_ugv).map(|g| env.ugv_node(g)).collect();
        env.step(&row.uav, &row.ugv)
            .map_err(|e| StudyError::Invalid(format!("replaying the action file: {e}")))?;
        for (u, v) in env.uavs().iter().enumerate() {
            uavs[u].push([v.x, v.y]);
        }
        for (g, v) in env.ugvs().iter().enumerate() {
            let (a, b) = (before[g], env.ugv_node(g));
            if a != b {
                let from = campus.grid[a].graph_index;
                let to = campus.grid[b].graph_index;
                let start = ugvs[g].last().copied().unwrap_or([v.x, v.y]);
                if let Some(trip) = router.trip(from, to, b, start) {
                    ugvs[g].extend_from_slice(trip.points());
                }
            }
            ugvs[g].push([v.x, v.y]);
        }
    }
    let pois = env
        .pois()
        .iter()
        .map(|p| [p.x, p.y, p.data / sc.poi_data0])
        .collect();
    Ok(Trace { uavs, ugvs, pois })
}

/// Draws a trajectory map (Fig. 2 style) into `path`: the road graph in grey, PoIs shaded by the
/// data left at the end (light = collected, dark red = untouched), one coloured path per vehicle
/// (UAVs solid with dots per slot, UGVs thick along the road), starts marked with a square.
/// East is to the right, north up.
///
/// # Errors
/// A refused action or a drawing error.
pub fn trajectory(
    env: &mut Env,
    file: &ActionFile,
    path: &Path,
    title: &str,
) -> Result<(), StudyError> {
    let tr = trace(env, file)?;
    let sc = *env.scenario();
    let campus = env.campus().clone();
    let (max_x, max_y) = (sc.max_x, sc.max_y);
    // Map campus (x south, y east) to plot (east, north).
    let p = move |q: [f64; 2]| (q[1], max_x - q[0]);
    let roads: Vec<Vec<(f64, f64)>> = campus
        .graph
        .edges
        .iter()
        .map(|e| {
            let a = &campus.graph.nodes[e.from];
            let b = &campus.graph.nodes[e.to];
            let (ax, ay) = campus.frame.lonlat_to_xy(a.lon, a.lat);
            let (bx, by) = campus.frame.lonlat_to_xy(b.lon, b.lat);
            vec![p([ax, ay]), p([bx, by])]
        })
        .collect();
    let w = 900u32;
    let h = ((w as f64 - 120.0) * max_x / max_y + 140.0).round() as u32;
    let w = w + LEGEND_W;
    render!(path, (w, h.clamp(300, 1400)), |root: &_| draw_map(
        root, title, max_x, max_y, &roads, &tr, &p
    ))
}

/// Replays an action file on `campus` with the scenario `overrides` (over the `reference`
/// profile) and draws its map into `out` ([`trajectory`]). The default title names the file,
/// the campus and the episode's λ and ψ. Returns the episode's metrics. This is
/// `agsc plot trajectory`, and `study collect` draws its per-cell maps with it.
///
/// # Errors
/// An unknown campus or bad override, an unreadable action file, a refused action, or a
/// drawing error.
pub fn trajectory_file(
    campus: &str,
    overrides: &crate::scenario::ScenarioOverrides,
    actions: &Path,
    out: &Path,
    title: Option<String>,
) -> Result<agsc_core::metrics::Metrics, StudyError> {
    let c = agsc_core::Campus::from_name(campus).ok_or_else(|| {
        StudyError::Invalid(format!("campus \"{campus}\" (expected purdue or ncsu)"))
    })?;
    let mut env = crate::scenario::load_env_with(c, agsc_core::Profile::Reference, None, overrides)
        .map_err(|e| StudyError::Invalid(e.to_string()))?;
    let sc = *env.scenario();
    let file = crate::sim::replay::read_action_file(actions, sc.num_uav, sc.num_ugv, sc.num_slots)
        .map_err(|e| StudyError::Invalid(e.to_string()))?;
    let r = crate::sim::replay::replay(&mut env, &file, actions)
        .map_err(|e| StudyError::Invalid(e.to_string()))?;
    let title = title.unwrap_or_else(|| {
        format!(
            "{} on {}: λ = {:.3}, ψ = {:.3}",
            actions
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            sc.campus.name(),
            r.metrics.lambda,
            r.metrics.psi
        )
    });
    trajectory(&mut env, &file, out, &title)?;
    Ok(r.metrics)
}

fn draw_map<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    max_x: f64,
    max_y: f64,
    roads: &[Vec<(f64, f64)>],
    tr: &Trace,
    p: &dyn Fn([f64; 2]) -> (f64, f64),
) -> Result<(), String> {
    root.fill(&WHITE).map_err(s)?;
    let (w, _) = root.dim_in_pixel();
    let (plot, side) = root.split_horizontally(w.saturating_sub(LEGEND_W));
    let mut entries: Vec<(String, RGBColor, Key)> = vec![
        ("PoI, all data left".into(), RGBColor(150, 0, 20), Key::Dot),
        ("PoI, emptied".into(), RGBColor(225, 225, 225), Key::Dot),
        ("road".into(), RGBColor(190, 190, 190), Key::Line(1)),
    ];
    let mut chart = ChartBuilder::on(&plot)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..max_y, 0.0..max_x)
        .map_err(s)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("east (m)")
        .y_desc("north (m)")
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 15))
        .draw()
        .map_err(s)?;
    let grey = RGBColor(190, 190, 190);
    chart
        .draw_series(
            roads
                .iter()
                .map(|r| PathElement::new(r.clone(), grey.stroke_width(1))),
        )
        .map_err(s)?;
    // PoIs: light grey when emptied, dark red when untouched.
    chart
        .draw_series(tr.pois.iter().map(|q| {
            let f = q[2].clamp(0.0, 1.0);
            let mix = |a: f64, b: f64| (a + (b - a) * f).round() as u8;
            let c = RGBColor(mix(225.0, 150.0), mix(225.0, 0.0), mix(225.0, 20.0));
            Circle::new(p([q[0], q[1]]), 4, c.filled())
        }))
        .map_err(s)?;
    // UGVs first, the first one widest, so UGVs sharing a road all stay visible.
    let nu = tr.uavs.len();
    for (g, path) in tr.ugvs.iter().enumerate() {
        let c = colour(nu + g);
        let width = 8u32.saturating_sub(2 * g as u32).max(2);
        let pts: Vec<(f64, f64)> = path.iter().map(|&q| p(q)).collect();
        chart
            .draw_series(std::iter::once(PathElement::new(
                pts.clone(),
                c.stroke_width(width),
            )))
            .map_err(s)?;
        entries.push((format!("UGV {} (on roads)", g + 1), c, Key::Line(width)));
        if let Some(&s0) = pts.first() {
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(s0.0 - 14.0, s0.1 - 14.0), (s0.0 + 14.0, s0.1 + 14.0)],
                    c.filled(),
                )))
                .map_err(s)?;
        }
    }
    for (u, path) in tr.uavs.iter().enumerate() {
        let c = colour(u);
        let pts: Vec<(f64, f64)> = path.iter().map(|&q| p(q)).collect();
        chart
            .draw_series(std::iter::once(PathElement::new(
                pts.clone(),
                c.stroke_width(2),
            )))
            .map_err(s)?;
        entries.push((format!("UAV {}", u + 1), c, Key::Line(2)));
        chart
            .draw_series(pts.iter().map(|&q| Circle::new(q, 2, c.filled())))
            .map_err(s)?;
        if let Some(&s0) = pts.first() {
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(s0.0 - 12.0, s0.1 - 12.0), (s0.0 + 12.0, s0.1 + 12.0)],
                    c.stroke_width(2),
                )))
                .map_err(s)?;
        }
    }
    entries.push(("start (square)".into(), BLACK, Key::Line(0)));
    side_legend(&side, &entries)
}

/// The learned coordination angles per agent over training (Fig. 11(d)) from a run's
/// `log.jsonl`: φ and θ (the paper's χ) in degrees against transitions, one line per agent, two
/// panels stacked.
///
/// # Errors
/// An unreadable log, a log without LCF angles (a method without CoPO / h-CoPO), or a drawing
/// error.
pub fn lcf_figure(run: &Path, path: &Path) -> Result<(), StudyError> {
    let log = run.join("log.jsonl");
    let text = std::fs::read_to_string(&log).map_err(super::io_err(&log))?;
    let mut phi: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut theta: Vec<Vec<(f64, f64)>> = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let v: serde_json::Value = serde_json::from_str(line).map_err(|e| StudyError::Parse {
            path: log.clone(),
            message: format!("line {}: {e}", n + 1),
        })?;
        let x = v
            .get("total_steps")
            .and_then(|s| s.as_f64())
            .unwrap_or(f64::NAN);
        let agents = v
            .get("agents")
            .and_then(|a| a.as_array())
            .cloned()
            .unwrap_or_default();
        for (k, a) in agents.iter().enumerate() {
            if phi.len() <= k {
                phi.push(Vec::new());
                theta.push(Vec::new());
            }
            if let Some(p) = a.get("phi_deg").and_then(|p| p.as_f64()) {
                phi[k].push((x, p));
            }
            if let Some(t) = a.get("theta_deg").and_then(|p| p.as_f64()) {
                theta[k].push((x, t));
            }
        }
    }
    if phi.iter().all(Vec::is_empty) {
        return Err(StudyError::Invalid(format!(
            "{}: no LCF angles logged (phi_deg is null: the method has no CoPO / h-CoPO)",
            log.display()
        )));
    }
    let cfg = crate::learn::config::TrainConfig::from_stored_file(&run.join("config.toml"))
        .map_err(|e| StudyError::Invalid(e.to_string()))?;
    let sc = cfg
        .scenario()
        .map_err(|e| StudyError::Invalid(e.to_string()))?;
    let names = crate::scenario::agent_names(&sc);
    let mk = |series: &[Vec<(f64, f64)>], what: &str| LineFigure {
        title: format!("{what} per agent ({})", cfg.algo.name()),
        x_label: "transitions".into(),
        y_label: format!("{what} (degrees)"),
        lines: series
            .iter()
            .enumerate()
            .filter(|(_, v)| !v.is_empty())
            .map(|(k, v)| Line {
                label: names
                    .get(k)
                    .cloned()
                    .unwrap_or_else(|| format!("agent {k}")),
                points: v.clone(),
                interval: None,
            })
            .collect(),
        error_bars: false,
    };
    let top = mk(&phi, "LCF φ");
    let bottom = mk(&theta, "LCF θ (χ)");
    render!(path, (900 + LEGEND_W, 900), |root: &DrawingArea<
        _,
        Shift,
    >| {
        let (a, b) = root.split_vertically(450);
        draw_lines(&a, &top, LEGEND_W)?;
        if bottom.lines.is_empty() {
            Ok(())
        } else {
            draw_lines(&b, &bottom, LEGEND_W)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::{centred_mean, curve_half_window, legend_width, tick_label, LEGEND_W};

    #[test]
    fn curves_are_drawn_through_a_centred_window() {
        let v = [1.0, 2.0, 3.0, 10.0, f64::NAN, 5.0];
        assert_eq!(centred_mean(&v, 0)[..4], v[..4]);
        let m = centred_mean(&v, 1);
        assert_eq!(m[0], 1.5); // the window is cut at the start
        assert_eq!(m[1], 2.0);
        assert_eq!(m[3], 6.5); // the NaN is left out
        assert_eq!(m[4], 7.5);
        assert_eq!(m[5], 5.0);
        assert_eq!((curve_half_window(99), curve_half_window(489)), (0, 4));
    }

    #[test]
    fn a_long_legend_label_widens_the_legend_instead_of_being_cut() {
        let short = legend_width(["ippo (n = 5)"].into_iter());
        let long = legend_width(["hi-madrl-ent-const-k5-ugv10 (n = 5)"].into_iter());
        assert_eq!(short, LEGEND_W);
        assert!(long > LEGEND_W + 60, "{long}");
    }

    #[test]
    fn ticks_read_as_people_write_them() {
        for (x, want) in [
            (0.0, "0"),
            (3.0, "3"),
            (10.0, "10"),
            (9999.0, "9999"),
            (200_000.0, "200k"),
            (1_000_000.0, "1M"),
            (1_500_000.0, "1.5M"),
            (0.25, "0.25"),
            (-7.0, "-7"),
            (2.5, "2.5"),
        ] {
            assert_eq!(tick_label(x), want, "{x}");
        }
    }
}
