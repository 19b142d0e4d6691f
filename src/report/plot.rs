//! Publication-style line figures (SVG and PNG from the same drawing code): stacked panels,
//! each in a closed frame, labelled axes with units, legends. Log axes are drawn as log10 of
//! the data over whole decades: labelled at 1, 2 and 5 × 10^k over three decades or less, at
//! each power of ten otherwise, with minor ticks and lines at 2…9 × 10^k; time axes read
//! h:mm:ss; the margins make room for the labels at the frame's ends; the legend goes in the
//! corner that covers no data (the axis grows headroom when none is free), each swatch in
//! its line's style. Every point is drawn inside its panel's frame.

use std::path::{Path, PathBuf};
use std::sync::Once;

use anyhow::{anyhow, Context, Result};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::units::{format_duration, DurationStyle};

/// The font used for every figure (shipped in the repository: PNG text needs a TTF).
const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

fn register_font() -> Result<()> {
    static ONCE: Once = Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        result = plotters::style::register_font(FAMILY, FontStyle::Normal, FONT)
            .map_err(|_| anyhow!("the bundled font is not a valid TTF"));
    });
    result
}

/// Colours for series, chosen to stay distinct in print and for common colour blindness.
pub const PALETTE: [RGBColor; 6] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
];

/// A colour index that draws in ink (near black: the simulator's truth) instead of a palette
/// colour.
pub const INK: usize = usize::MAX;
/// The ink: near black, apart from the black of frames, axes and ticks.
pub const INK_RGB: RGBColor = RGBColor(40, 40, 40);

fn colour(i: usize) -> RGBColor {
    if i == INK {
        INK_RGB
    } else {
        PALETTE[i % PALETTE.len()]
    }
}

/// What a series draws: a line (with its band and markers), a band alone, or a line of the
/// legend with no data (a note on what is not drawn, and why).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Look {
    #[default]
    Line,
    Band,
    Note,
}

#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub color: usize,
    /// Draw a marker at every `marker_every`-th point (0: none; 1: sparse data such as
    /// checkpoints).
    pub marker_every: usize,
    /// Markers drawn open (white inside), so that a line under them stays visible.
    pub hollow: bool,
    /// (dash, gap) in pixels, None for a solid line.
    pub dash: Option<(u32, u32)>,
    /// A 1-px line whatever the data (one drawn over another it must not hide).
    pub thin: bool,
    /// A shaded band (x, low, high) behind the line, in the series' colour (a spread).
    pub band: Vec<(f64, f64, f64)>,
    pub look: Look,
}

impl Series {
    pub fn line(name: impl Into<String>, color: usize, points: Vec<(f64, f64)>) -> Series {
        Series {
            name: name.into(),
            points,
            color,
            marker_every: 0,
            hollow: false,
            dash: None,
            thin: false,
            band: Vec::new(),
            look: Look::Line,
        }
    }

    /// A shaded band (x, low, high) with no line, its legend swatch a shaded box.
    pub fn band_only(name: impl Into<String>, color: usize, band: Vec<(f64, f64, f64)>) -> Series {
        Series {
            look: Look::Band,
            ..Series::line(name, color, Vec::new()).with_band(band)
        }
    }

    /// A legend line of text alone.
    pub fn note(text: impl Into<String>) -> Series {
        Series {
            look: Look::Note,
            ..Series::line(text, 0, Vec::new())
        }
    }

    pub fn with_band(mut self, band: Vec<(f64, f64, f64)>) -> Series {
        self.band = band;
        self
    }

    pub fn with_markers(mut self) -> Series {
        self.marker_every = 1;
        self
    }

    /// Open markers at every `n`-th point.
    pub fn with_open_markers(mut self, n: usize) -> Series {
        self.marker_every = n.max(1);
        self.hollow = true;
        self
    }

    pub fn dashed(mut self) -> Series {
        self.dash = Some((6, 4));
        self
    }

    pub fn with_dash(mut self, dash: u32, gap: u32) -> Series {
        self.dash = Some((dash.max(1), gap.max(1)));
        self
    }

    pub fn thin(mut self) -> Series {
        self.thin = true;
        self
    }
}

/// What a linear x axis counts, for clock-style tick labels.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum TimeAxis {
    /// Plain numbers.
    #[default]
    None,
    /// Seconds, labelled h:mm:ss.
    Seconds,
    /// Hours, labelled h:mm (h:mm:ss when the span is under 0.1 h).
    Hours,
}

impl TimeAxis {
    /// The clock label of `v` on an axis that spans `span` (None: a plain number).
    fn label(self, v: f64, span: f64) -> Option<String> {
        let (seconds, style) = match self {
            TimeAxis::None => return None,
            TimeAxis::Seconds => (v, DurationStyle::ClockSeconds),
            TimeAxis::Hours if span < 0.1 => (v * 3600.0, DurationStyle::ClockSeconds),
            TimeAxis::Hours => (v * 3600.0, DurationStyle::ClockMinutes),
        };
        Some(format_duration(seconds, style))
    }
}

#[derive(Debug, Clone, Default)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub log_x: bool,
    pub log_y: bool,
    pub series: Vec<Series>,
    /// Put the legend at the upper left when no corner is free of data (otherwise the
    /// corner that covers no data is chosen by itself).
    pub legend_left: bool,
    /// Clock labels on the x axis.
    pub x_time: TimeAxis,
}

#[derive(Debug, Clone)]
pub struct Figure {
    pub title: String,
    pub panels: Vec<Panel>,
    pub size: (u32, u32),
}

/// Write each figure as [`Figure::save`] does, every target checked before the first is drawn:
/// a refusal leaves nothing written (`model --plot` wrote Fig. 5, then refused Fig. 6's name
/// with exit 2, "found before anything ran"; an audit).
pub fn save_all(dir: &Path, figures: &[(Figure, String)]) -> Result<Vec<PathBuf>> {
    for (_, name) in figures {
        Figure::check_targets(dir, name)?;
    }
    let mut out = Vec::new();
    for (figure, name) in figures {
        out.extend(figure.save(dir, name)?);
    }
    Ok(out)
}

impl Figure {
    /// `dir/name.svg` and `dir/name.png`, each free or a figure of its format (which is
    /// replaced); anything else is a bad-input error naming it.
    fn check_targets(dir: &Path, name: &str) -> Result<[PathBuf; 2]> {
        use crate::output::{check_kind, Kind};
        let paths = [
            dir.join(format!("{name}.svg")),
            dir.join(format!("{name}.png")),
        ];
        for path in &paths {
            check_kind("figure", path, Kind::Figure, false)?;
        }
        Ok(paths)
    }

    /// Write `dir/name.svg` and `dir/name.png`; returns both paths. Each is drawn in memory
    /// and written whole through the output layer: an existing figure is replaced, anything
    /// else at either name is refused before anything is drawn.
    pub fn save(&self, dir: &Path, name: &str) -> Result<Vec<PathBuf>> {
        use crate::output::write_whole;
        register_font()?;
        let [svg, png] = Figure::check_targets(dir, name)?;
        let mut text = String::new();
        {
            let root = SVGBackend::with_string(&mut text, self.size).into_drawing_area();
            self.draw(&root)
                .with_context(|| format!("drawing {}", svg.display()))?;
            root.present()
                .map_err(|e| anyhow!("drawing {}: {e:?}", svg.display()))?;
        }
        write_whole("figure", &svg, true, text.as_bytes())?;
        let (w, h) = self.size;
        let mut pixels = vec![0u8; w as usize * h as usize * 3];
        {
            let root = BitMapBackend::with_buffer(&mut pixels, self.size).into_drawing_area();
            self.draw(&root)
                .with_context(|| format!("drawing {}", png.display()))?;
            root.present()
                .map_err(|e| anyhow!("drawing {}: {e:?}", png.display()))?;
        }
        let bytes =
            encode_png(&pixels, w, h).with_context(|| format!("encoding {}", png.display()))?;
        write_whole("figure", &png, true, &bytes)?;
        Ok(vec![svg, png])
    }

    /// Draw every panel on `root`; returns each panel's frame (its plot area) in pixels.
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<Vec<Frame>> {
        let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e:?}");
        root.fill(&WHITE).map_err(err)?;
        let body = root.titled(&self.title, (FAMILY, 22)).map_err(err)?;
        let areas = body.split_evenly((self.panels.len().max(1), 1));
        self.panels
            .iter()
            .zip(areas.iter())
            .map(|(panel, area)| draw_panel(panel, area).map_err(err))
            .collect()
    }
}

/// An RGB8 image as PNG, with the settings plotters' own encoder (the `image` crate's
/// `PngEncoder::new`) uses: fast compression, adaptive filtering; the same bytes.
fn encode_png(pixels: &[u8], w: u32, h: u32) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    let mut encoder = ::png::Encoder::new(&mut bytes, w, h);
    encoder.set_color(::png::ColorType::Rgb);
    encoder.set_depth(::png::BitDepth::Eight);
    encoder.set_compression(::png::Compression::Fast);
    encoder.set_filter(::png::FilterType::Sub);
    encoder.set_adaptive_filter(::png::AdaptiveFilterType::Adaptive);
    let mut writer = encoder.write_header()?;
    writer.write_image_data(pixels)?;
    writer.finish()?;
    Ok(bytes)
}

/// A panel's plot area in pixels of the figure: (left, top, right, bottom).
pub type Frame = (i32, i32, i32, i32);

type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;
type Drawn<DB, T = ()> = Result<T, DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

fn transform(p: &Panel, (x, y): (f64, f64)) -> Option<(f64, f64)> {
    let x = if p.log_x { x.log10() } else { x };
    let y = if p.log_y { y.log10() } else { y };
    (x.is_finite() && y.is_finite()).then_some((x, y))
}

/// Axis values beyond this are drawn at its edge: the axis arithmetic (span, padding, ticks)
/// must stay finite, or plotters' tick search never ends (a corrupt 1.7e308 V cell did that).
const AXIS_LIMIT: f64 = 1e300;

fn range(values: impl Iterator<Item = f64>, pad: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values {
        let v = v.clamp(-AXIS_LIMIT, AXIS_LIMIT);
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo > hi {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        let d = if lo.abs() > 1e-12 {
            lo.abs() * 0.1
        } else {
            1.0
        };
        return (lo - d, hi + d);
    }
    let d = (hi - lo) * pad;
    (lo - d, hi + d)
}

/// A power of ten as an axis writes it: `0.01`, `1`, `1000`, `1e-14`, `1e6`.
pub fn decade_label(k: i64) -> String {
    if (-3..=4).contains(&k) {
        format!("{}", 10f64.powi(k as i32))
    } else {
        format!("1e{k}")
    }
}

/// A log axis over whole decades (log10 units).
fn decades((lo, hi): (f64, f64)) -> (f64, f64) {
    let (lo, hi) = (lo.floor(), hi.ceil());
    if hi - lo < 1.0 {
        (lo, lo + 1.0)
    } else {
        (lo, hi)
    }
}

/// Legend box size in pixels: swatch, gap, the longest name, padding; one row per series.
fn legend_px(p: &Panel) -> (f64, f64) {
    let names: Vec<&Series> = p.series.iter().filter(|s| !s.name.is_empty()).collect();
    let chars = names
        .iter()
        .map(|s| s.name.chars().count())
        .max()
        .unwrap_or(0);
    (
        22.0 + 14.0 + 7.2 * chars as f64 + 16.0,
        names.len() as f64 * 18.0 + 12.0,
    )
}

const CORNERS: [SeriesLabelPosition; 4] = [
    SeriesLabelPosition::UpperRight,
    SeriesLabelPosition::UpperLeft,
    SeriesLabelPosition::LowerRight,
    SeriesLabelPosition::LowerLeft,
];

/// Points of the data (in axis fractions 0…1) that a legend of `fw` × `fh` in `corner` would
/// cover; line segments are followed between their points.
fn covered(lines: &[Vec<(f64, f64)>], corner: usize, fw: f64, fh: f64) -> usize {
    let (x_lo, x_hi) = if corner.is_multiple_of(2) {
        (1.0 - fw, 1.0)
    } else {
        (0.0, fw)
    };
    let (y_lo, y_hi) = if corner < 2 {
        (1.0 - fh, 1.0)
    } else {
        (0.0, fh)
    };
    let inside = |(x, y): (f64, f64)| x >= x_lo && x <= x_hi && y >= y_lo && y <= y_hi;
    let mut n = 0;
    for line in lines {
        n += line.iter().filter(|&&q| inside(q)).count();
        for w in line.windows(2) {
            let (a, b) = (w[0], w[1]);
            n += (1..8)
                .map(|i| {
                    let f = i as f64 / 8.0;
                    (a.0 + f * (b.0 - a.0), a.1 + f * (b.1 - a.1))
                })
                .filter(|&q| inside(q))
                .count();
        }
    }
    n
}

/// One axis of a panel: its range in drawn units (log10 of the data on a log axis).
#[derive(Debug, Clone, Copy)]
struct Axis {
    lo: f64,
    hi: f64,
    log: bool,
    time: TimeAxis,
}

impl Axis {
    /// The label of a linear axis at `v` (plotters picks where).
    fn label(&self, v: f64) -> String {
        self.time
            .label(v, self.hi - self.lo)
            .unwrap_or_else(|| plain(v))
    }

    /// The labels a margin must make room for, in order along the axis: a log axis's own, a
    /// linear axis's at round values about a tenth of its span apart (as plotters places
    /// its ten).
    fn labels(&self) -> Vec<String> {
        if self.log {
            return log_labels(self.lo, self.hi)
                .into_iter()
                .map(|(_, l)| l)
                .collect();
        }
        let raw = (self.hi - self.lo) / 10.0;
        if !(raw.is_finite() && raw > 0.0) {
            return vec![self.label(self.lo)];
        }
        let mag = 10f64.powf(raw.log10().floor());
        let step = [1.0, 2.0, 5.0, 10.0]
            .into_iter()
            .map(|m| m * mag)
            .find(|&st| st >= raw)
            .unwrap_or(10.0 * mag);
        let first = (self.lo / step).ceil() as i64;
        (0..=11)
            .map(|i| (first + i) as f64 * step)
            .take_while(|&v| v <= self.hi)
            .map(|v| self.label(v))
            .collect()
    }
}

/// A linear axis's number; `+ 0.0` keeps "-0" off the axis.
fn plain(v: f64) -> String {
    format!("{}", (v * 1e4).round() / 1e4 + 0.0)
}

/// Where a log axis (in log10 units, whole decades) is labelled, and how: at 1, 2 and 5 ×
/// 10^k when it spans three decades or less (labels at the decades alone would be two to
/// four numbers), at each power of ten otherwise.
pub fn log_labels(lo: f64, hi: f64) -> Vec<(f64, String)> {
    let mantissas: &[u32] = if hi - lo <= 3.0 + 1e-9 {
        &[1, 2, 5]
    } else {
        &[1]
    };
    let mut out = Vec::new();
    // (The range is clamped to ±AXIS_LIMIT: at most ~600 decades.)
    let mut k = lo.floor() as i64;
    while k as f64 <= hi + 1e-9 {
        for &m in mantissas {
            let v = k as f64 + f64::from(m).log10();
            if v >= lo - 1e-9 && v <= hi + 1e-9 {
                out.push((v, mantissa_label(m, k)));
            }
        }
        k += 1;
    }
    out
}

/// m × 10^k as an axis writes it: `0.2`, `5`, `2000`, `2e-14`.
fn mantissa_label(m: u32, k: i64) -> String {
    if m == 1 {
        return decade_label(k);
    }
    if (-3..=4).contains(&k) {
        // Division for k < 0: 5 / 1000 is 0.005 exactly as printed, 5 × 0.001 is not.
        let v = if k < 0 {
            f64::from(m) / 10f64.powi(-k as i32)
        } else {
            f64::from(m) * 10f64.powi(k as i32)
        };
        format!("{v}")
    } else {
        format!("{m}e{k}")
    }
}

/// 2…9 × 10^k strictly inside (lo, hi), in log10 units.
fn minors(lo: f64, hi: f64) -> Vec<f64> {
    let mut out = Vec::new();
    let mut k = lo.floor();
    while k < hi {
        for m in 2..10 {
            let v = k + f64::from(m).log10();
            if v > lo && v < hi {
                out.push(v);
            }
        }
        k += 1.0;
    }
    out
}

/// The font size of tick labels and legends, px.
const LABEL_PX: u32 = 13;

/// A label's width estimated for margins: DejaVu Sans averages under 0.6 em a character for
/// digits, lower case and punctuation.
fn text_px(s: &str) -> f64 {
    s.chars().count() as f64 * f64::from(LABEL_PX) * 0.6
}

/// Room around the plot area, px, from the labels it must hold.
#[derive(Debug, Clone, Copy)]
struct Margins {
    /// Right of the frame: the last x label is centred on its right edge.
    right: u32,
    /// Left of the frame: the y labels, their ticks and the rotated axis title.
    y_area: u32,
}

const MARGIN: u32 = 12;
const X_LABEL_AREA: u32 = 42;

fn margins(x: &Axis, y: &Axis) -> Margins {
    let half = x.labels().last().map_or(0.0, |l| text_px(l) / 2.0);
    let widest = y.labels().iter().map(|l| text_px(l)).fold(0.0, f64::max);
    Margins {
        right: (half.ceil() as u32 + 6).max(MARGIN),
        // tick (5) and gap (5), the labels, a gap and the title's line (≈ 30).
        y_area: ((widest + 40.0).ceil() as u32).max(70),
    }
}

/// Points per series, in drawn units.
type Lines = Vec<Vec<(f64, f64)>>;

/// The points of each series and the outline of each band, in drawn units.
fn panel_data(p: &Panel) -> (Lines, Lines) {
    let data = p
        .series
        .iter()
        .map(|s| s.points.iter().filter_map(|&pt| transform(p, pt)).collect())
        .collect();
    // A band as a closed outline: along its low edge, back along its high edge.
    let bands = p
        .series
        .iter()
        .map(|s| {
            let low = s.band.iter().map(|&(x, lo, _)| (x, lo));
            let high = s.band.iter().rev().map(|&(x, _, hi)| (x, hi));
            low.chain(high).filter_map(|pt| transform(p, pt)).collect()
        })
        .collect();
    (data, bands)
}

/// The axes' ranges over every point and band (whole decades on a log axis).
fn axes(p: &Panel, data: &[Vec<(f64, f64)>], bands: &[Vec<(f64, f64)>]) -> (Axis, Axis) {
    let all = || data.iter().chain(bands).flatten();
    let (mut x0, mut x1) = range(all().map(|q| q.0), 0.01);
    let (mut y0, mut y1) = range(all().map(|q| q.1), 0.05);
    if p.log_x {
        (x0, x1) = decades(range(all().map(|q| q.0), 0.0));
    }
    if p.log_y {
        (y0, y1) = decades(range(all().map(|q| q.1), 0.0));
    }
    (
        Axis {
            lo: x0,
            hi: x1,
            log: p.log_x,
            time: p.x_time,
        },
        Axis {
            lo: y0,
            hi: y1,
            log: p.log_y,
            time: TimeAxis::None,
        },
    )
}

/// The legend's corner: the one whose box covers no data; if none is free, the top of the y
/// axis grows until the data sit below the legend (on a log axis, to the next decade).
fn place_legend(
    p: &Panel,
    lines: &[Vec<(f64, f64)>],
    (w, h): (u32, u32),
    x: &Axis,
    y: &mut Axis,
) -> usize {
    let corner = if p.legend_left { 1 } else { 0 };
    if !p.series.iter().any(|s| !s.name.is_empty()) {
        return corner;
    }
    let m = margins(x, y);
    let plot_w = (f64::from(w) - f64::from(m.y_area + m.right + MARGIN)).max(1.0);
    let plot_h = (f64::from(h) - f64::from(X_LABEL_AREA + 2 * MARGIN) - 22.0).max(1.0);
    let (lw, lh) = legend_px(p);
    let (fw, fh) = ((lw + 10.0) / plot_w, (lh + 10.0) / plot_h);
    let norm: Vec<Vec<(f64, f64)>> = lines
        .iter()
        .map(|l| {
            l.iter()
                .map(|&(a, b)| ((a - x.lo) / (x.hi - x.lo), (b - y.lo) / (y.hi - y.lo)))
                .collect()
        })
        .collect();
    if let Some(free) = (0..4).find(|&c| covered(&norm, c, fw, fh) == 0) {
        return free;
    }
    if fh < 0.6 {
        let grow = (y.hi - y.lo) * fh / (1.0 - fh);
        y.hi = if y.log {
            (y.hi + grow).ceil()
        } else {
            y.hi + grow
        };
    }
    corner
}

fn draw_panel<DB: DrawingBackend>(p: &Panel, area: &DrawingArea<DB, Shift>) -> Drawn<DB, Frame> {
    let (data, bands) = panel_data(p);
    let (x, mut y) = axes(p, &data, &bands);
    let lines: Vec<Vec<(f64, f64)>> = data.iter().chain(&bands).cloned().collect();
    let corner = place_legend(p, &lines, area.dim_in_pixel(), &x, &mut y);
    let m = margins(&x, &y);
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, (FAMILY, 17))
        .margin(MARGIN)
        .margin_right(m.right)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(m.y_area)
        .build_cartesian_2d(x.lo..x.hi, y.lo..y.hi)?;
    draw_axes(p, &mut chart, area, &x, &y)?;
    // Every point within the axes: only values clamped at AXIS_LIMIT lie beyond them.
    let inside = |pts: &Vec<(f64, f64)>| -> Vec<(f64, f64)> {
        pts.iter()
            .map(|&(a, b)| (a.clamp(x.lo, x.hi), b.clamp(y.lo, y.hi)))
            .collect()
    };
    for (s, outline) in p.series.iter().zip(&bands) {
        if outline.len() >= 3 {
            let fill = colour(s.color).mix(0.2).filled();
            chart.draw_series(std::iter::once(Polygon::new(inside(outline), fill)))?;
        }
    }
    for (s, pts) in p.series.iter().zip(&data) {
        draw_series(&mut chart, s, &inside(pts))?;
    }
    let frame = draw_frame(&chart, area, &x, &y)?;
    if p.series.iter().any(|s| !s.name.is_empty()) {
        chart
            .configure_series_labels()
            .label_font((FAMILY, LABEL_PX))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(CORNERS[corner].clone())
            .draw()?;
    }
    Ok(frame)
}

/// The mesh (grid, ticks, labels, axis titles); on a log axis also its minor lines and
/// ticks at 2…9 × 10^k and its labels, drawn here: plotters' mesh only knows evenly spaced
/// values of log10.
fn draw_axes<DB: DrawingBackend>(
    p: &Panel,
    chart: &mut Chart<DB>,
    area: &DrawingArea<DB, Shift>,
    x: &Axis,
    y: &Axis,
) -> Drawn<DB> {
    let x_fmt = |v: &f64| if x.log { String::new() } else { x.label(*v) };
    let y_fmt = |v: &f64| if y.log { String::new() } else { plain(*v) };
    // A log axis: a key point (grid line and tick) at each power of ten.
    let count = |a: &Axis| {
        if a.log {
            (a.hi - a.lo).round() as usize + 1
        } else {
            10
        }
    };
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(&p.x_label)
        .y_desc(&p.y_label)
        .label_style((FAMILY, LABEL_PX))
        .axis_desc_style((FAMILY, 15))
        .x_labels(count(x))
        .y_labels(count(y))
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .light_line_style(RGBColor(235, 235, 235));
    if x.log {
        mesh.x_max_light_lines(0);
    }
    if y.log {
        mesh.y_max_light_lines(0);
    }
    mesh.draw()?;
    let minor = RGBColor(225, 225, 225);
    let base = area.get_base_pixel();
    let at = |chart: &Chart<DB>, q: (f64, f64)| {
        let (a, b) = chart.backend_coord(&q);
        (a - base.0, b - base.1)
    };
    let font = (FAMILY, LABEL_PX).into_font().color(&BLACK);
    if x.log {
        for v in minors(x.lo, x.hi) {
            let grid = vec![(v, y.lo), (v, y.hi)];
            chart.draw_series(std::iter::once(PathElement::new(
                grid,
                minor.stroke_width(1),
            )))?;
            let (px, py) = at(chart, (v, y.lo));
            area.draw(&PathElement::new(vec![(px, py), (px, py + 3)], BLACK))?;
        }
        let top = font.pos(Pos::new(HPos::Center, VPos::Top));
        for (v, text) in log_labels(x.lo, x.hi) {
            let (px, py) = at(chart, (v, y.lo));
            area.draw(&Text::new(text, (px, py + 9), top.clone()))?;
        }
    }
    if y.log {
        for v in minors(y.lo, y.hi) {
            let grid = vec![(x.lo, v), (x.hi, v)];
            chart.draw_series(std::iter::once(PathElement::new(
                grid,
                minor.stroke_width(1),
            )))?;
            let (px, py) = at(chart, (x.lo, v));
            area.draw(&PathElement::new(vec![(px - 3, py), (px, py)], BLACK))?;
        }
        let right = font.pos(Pos::new(HPos::Right, VPos::Center));
        for (v, text) in log_labels(y.lo, y.hi) {
            let (px, py) = at(chart, (x.lo, v));
            area.draw(&Text::new(text, (px - 9, py), right.clone()))?;
        }
    }
    Ok(())
}

/// A line's width, px: 2, or 1 where it turns back on itself between points closer than
/// its pen is wide (noise sampled more densely than the pixels). plotters fills a wide line
/// as one polygon whose inner corner at such a turn lies far off the line: the spikes that
/// crossed `tracking_end`'s error panel frame in the PNG.
fn stroke_px<DB: DrawingBackend>(chart: &Chart<DB>, pts: &[(f64, f64)], thin: bool) -> u32 {
    if thin {
        return 1;
    }
    let mut px: Vec<(i32, i32)> = pts.iter().map(|q| chart.backend_coord(q)).collect();
    px.dedup();
    let half = 1.0;
    let spikes = px.windows(3).any(|w| {
        let a = (f64::from(w[0].0 - w[1].0), f64::from(w[0].1 - w[1].1));
        let b = (f64::from(w[2].0 - w[1].0), f64::from(w[2].1 - w[1].1));
        let (la, lb) = (a.0.hypot(a.1), b.0.hypot(b.1));
        // φ: the angle between the two segments at the corner; the inner corner of the pen's
        // outline lies half/tan(φ/2) along them, beyond the shorter one if it is too short.
        let cos = ((a.0 * b.0 + a.1 * b.1) / (la * lb)).clamp(-1.0, 1.0);
        let tan_half = ((1.0 - cos) / (1.0 + cos)).sqrt();
        half / tan_half > la.min(lb)
    });
    if spikes {
        1
    } else {
        2
    }
}

/// One series: its line (solid or dashed), its markers, its legend swatch.
fn draw_series<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    s: &Series,
    pts: &[(f64, f64)],
) -> Drawn<DB> {
    let color = colour(s.color);
    let width = stroke_px(chart, pts, s.thin);
    let style = color.stroke_width(width);
    let line = if s.look == Look::Line { pts } else { &[] };
    let anno = match s.dash {
        Some((dash, gap)) => {
            chart.draw_series(DashedLineSeries::new(line.to_vec(), dash, gap, style))?
        }
        None => chart.draw_series(LineSeries::new(line.to_vec(), style))?,
    };
    // The swatch in the series' own style. A series without a name (a further piece of a
    // named line) has none.
    if !s.name.is_empty() {
        let clear = TRANSPARENT.stroke_width(1);
        // The pen in three pieces (one pattern of the dash; touching for a solid line), a
        // shaded box for a band, a marker's fill and outline; what a look has not is clear.
        let pieces = swatch_pieces(s.dash);
        let pen = if s.look == Look::Line { style } else { clear };
        let shade = if s.look == Look::Band {
            color.mix(0.2).filled()
        } else {
            TRANSPARENT.filled()
        };
        let (fill, edge) = match (s.look, s.marker_every > 0, s.hollow) {
            (Look::Line, true, false) => (color.filled(), color.stroke_width(1)),
            (Look::Line, true, true) => (WHITE.filled(), color.stroke_width(1)),
            _ => (TRANSPARENT.filled(), clear),
        };
        anno.label(&s.name).legend(move |(x, y)| {
            let piece = |(from, to): (i32, i32)| {
                let style = if to > from { pen } else { clear };
                PathElement::new(vec![(from, 0), (to, 0)], style)
            };
            EmptyElement::at((x, y))
                + Rectangle::new([(0, -5), (22, 5)], shade)
                + piece(pieces[0])
                + piece(pieces[1])
                + piece(pieces[2])
                + Circle::new((11, 0), 4, fill)
                + Circle::new((11, 0), 4, edge)
        });
    }
    if s.marker_every > 0 && s.look == Look::Line {
        let every = pts.iter().step_by(s.marker_every);
        if s.hollow {
            chart.draw_series(every.clone().map(|&q| Circle::new(q, 4, WHITE.filled())))?;
            chart.draw_series(every.map(|&q| Circle::new(q, 4, color.stroke_width(1))))?;
        } else {
            chart.draw_series(every.map(|&q| Circle::new(q, 4, color.filled())))?;
        }
    }
    Ok(())
}

/// A legend swatch's pen (22 px) as three pieces from..to: one pattern of the dash (the
/// rest of the swatch left blank), or touching for a solid line.
fn swatch_pieces(dash: Option<(u32, u32)>) -> [(i32, i32); 3] {
    let Some((d, g)) = dash else {
        return [(0, 8), (8, 16), (16, 22)];
    };
    let (d, g) = (d.min(22) as i32, g.min(22) as i32);
    let piece = |i: i32| {
        let from = (i * (d + g)).min(22);
        (from, (from + d).min(22))
    };
    [piece(0), piece(1), piece(2)]
}

/// The frame around the plot area (a closed box, as journals print it); returns it in
/// pixels of the figure.
fn draw_frame<DB: DrawingBackend>(
    chart: &Chart<DB>,
    area: &DrawingArea<DB, Shift>,
    x: &Axis,
    y: &Axis,
) -> Drawn<DB, Frame> {
    // plotters' axis lines lie a pixel left of and below the plot area: the frame's left
    // and bottom edges are drawn on them.
    let (left, top) = chart.backend_coord(&(x.lo, y.hi));
    let (right, bottom) = chart.backend_coord(&(x.hi, y.lo));
    let (left, bottom) = (left - 1, bottom + 1);
    let base = area.get_base_pixel();
    let rel = |(a, b): (i32, i32)| (a - base.0, b - base.1);
    area.draw(&Rectangle::new(
        [rel((left, top)), rel((right, bottom))],
        BLACK.stroke_width(1),
    ))?;
    Ok((left, top, right, bottom))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_labels_and_decades_read_as_people_write_them() {
        assert_eq!(TimeAxis::Seconds.label(14380.0, 1e4).unwrap(), "3:59:40");
        assert_eq!(TimeAxis::Hours.label(0.5, 4.0).unwrap(), "0:30");
        assert_eq!(TimeAxis::Hours.label(0.5, 0.05).unwrap(), "0:30:00");
        assert_eq!(TimeAxis::Seconds.label(-0.0, 1.0).unwrap(), "0:00:00");
        assert_eq!(TimeAxis::None.label(3.0, 1.0), None);
        assert_eq!(decade_label(-14), "1e-14");
        assert_eq!(decade_label(0), "1");
        assert_eq!(decade_label(-2), "0.01");
        assert_eq!(decades((-0.42, 0.63)), (-1.0, 1.0));
        assert_eq!(decades((2.34, 2.54)), (2.0, 3.0));
    }

    #[test]
    fn log_axes_are_labelled_at_1_2_5_over_three_decades_or_less() {
        let labels =
            |lo, hi| -> Vec<String> { log_labels(lo, hi).into_iter().map(|(_, l)| l).collect() };
        assert_eq!(
            labels(-1.0, 1.0),
            ["0.1", "0.2", "0.5", "1", "2", "5", "10"]
        );
        assert_eq!(labels(-3.0, 0.0)[..3], ["0.001", "0.002", "0.005"]);
        assert_eq!(
            labels(-3.0, 3.0),
            ["0.001", "0.01", "0.1", "1", "10", "100", "1000"]
        );
        assert_eq!(labels(-15.0, -14.0), ["1e-15", "2e-15", "5e-15", "1e-14"]);
        let (v, _) = log_labels(0.0, 1.0)[1];
        assert!((v - 2f64.log10()).abs() < 1e-12);
        assert_eq!(minors(0.0, 1.0).len(), 8);
    }

    /// A rough line sampled more densely than the pixels (a tracking error) stays inside its
    /// frame in the PNG: drawn 2 px wide, plotters' polygon of the line reached tens of pixels
    /// off it at the line's reversals, across the frame and the labels.
    #[test]
    fn a_rough_dense_line_stays_inside_its_frame_in_the_png() {
        register_font().unwrap();
        let mut state = 1u64;
        let pts: Vec<(f64, f64)> = (0..4000)
            .map(|i| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let noise = (state >> 33) as f64 / (1u64 << 31) as f64 - 0.5;
                (f64::from(i) * 0.005, (f64::from(i) * 0.01).sin() + noise)
            })
            .collect();
        let fig = Figure {
            title: "rough".into(),
            size: (600, 400),
            panels: vec![Panel {
                series: vec![Series::line("", 2, pts)],
                ..Panel::default()
            }],
        };
        let (w, h) = fig.size;
        let mut pixels = vec![0u8; (w * h * 3) as usize];
        let frames = {
            let root = BitMapBackend::with_buffer(&mut pixels, fig.size).into_drawing_area();
            let frames = fig.draw(&root).unwrap();
            root.present().unwrap();
            frames
        };
        let (l, t, r, b) = frames[0];
        let c = PALETTE[2];
        let (mut inside, mut outside) = (0, 0);
        for (i, px) in pixels.chunks(3).enumerate() {
            if px == [c.0, c.1, c.2] {
                let (x, y) = ((i as u32 % w) as i32, (i as u32 / w) as i32);
                if x < l || x > r || y < t || y > b {
                    outside += 1;
                } else {
                    inside += 1;
                }
            }
        }
        assert!(inside > 1000, "{inside} pixels of the line drawn");
        assert_eq!(outside, 0, "pixels of the line outside {:?}", frames[0]);
    }

    /// A legend box covers what lies under it, points or the segments between them.
    /// The PNG a figure writes reads back as its pixels (decoded by the same crate).
    #[test]
    fn a_png_reads_back_as_its_pixels() {
        let (w, h) = (7u32, 5u32);
        let pixels: Vec<u8> = (0..w * h * 3).map(|i| (i * 37 % 251) as u8).collect();
        let bytes = encode_png(&pixels, w, h).unwrap();
        let mut reader = ::png::Decoder::new(std::io::Cursor::new(bytes))
            .read_info()
            .unwrap();
        let mut out = vec![0u8; reader.output_buffer_size()];
        let info = reader.next_frame(&mut out).unwrap();
        assert_eq!((info.width, info.height), (w, h));
        assert_eq!(info.color_type, ::png::ColorType::Rgb);
        assert_eq!(&out[..info.buffer_size()], &pixels[..]);
    }

    #[test]
    fn a_legend_corner_counts_the_data_under_it() {
        // A line rising from the lower left to the upper right, two points only.
        let line = vec![vec![(0.0, 0.0), (1.0, 1.0)]];
        let (fw, fh) = (0.2, 0.2);
        assert!(covered(&line, 0, fw, fh) > 0, "upper right");
        assert!(covered(&line, 3, fw, fh) > 0, "lower left");
        assert_eq!(covered(&line, 1, fw, fh), 0, "upper left is free");
        assert_eq!(covered(&line, 2, fw, fh), 0, "lower right is free");
    }
}
