//! Publication-style line figures (SVG and PNG from the same drawing code): stacked panels,
//! labelled axes with units, legends. Log axes are drawn as log10 of the data over whole
//! decades, powers of ten labelled and 2…9 × 10^k as unlabelled minor lines; time axes read
//! h:mm:ss; the legend goes in the corner that covers no data (the axis grows headroom when
//! none is free), each swatch in its line's style.

use std::path::{Path, PathBuf};
use std::sync::Once;

use anyhow::{anyhow, Context, Result};
use image::ImageEncoder;
use plotters::coord::Shift;
use plotters::prelude::*;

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

#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub color: usize,
    /// Draw a marker at every point (sparse data such as checkpoints).
    pub markers: bool,
    pub dashed: bool,
    /// A shaded band (x, low, high) behind the line, in the series' colour (a spread).
    pub band: Vec<(f64, f64, f64)>,
}

impl Series {
    pub fn line(name: impl Into<String>, color: usize, points: Vec<(f64, f64)>) -> Series {
        Series {
            name: name.into(),
            points,
            color,
            markers: false,
            dashed: false,
            band: Vec::new(),
        }
    }

    pub fn with_band(mut self, band: Vec<(f64, f64, f64)>) -> Series {
        self.band = band;
        self
    }

    pub fn with_markers(mut self) -> Series {
        self.markers = true;
        self
    }

    pub fn dashed(mut self) -> Series {
        self.dashed = true;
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

impl Figure {
    /// Write `dir/name.svg` and `dir/name.png`; returns both paths. Each is drawn in memory
    /// and written whole through the output layer: an existing figure is replaced, anything
    /// else at either name is refused before anything is drawn.
    pub fn save(&self, dir: &Path, name: &str) -> Result<Vec<PathBuf>> {
        use crate::output::{check_kind, write_whole, Kind};
        register_font()?;
        let svg = dir.join(format!("{name}.svg"));
        let png = dir.join(format!("{name}.png"));
        for path in [&svg, &png] {
            check_kind("figure", path, Kind::Figure, false)?;
        }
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
        // The encoder plotters would have used for a path ending in .png, with its defaults.
        let mut bytes = Vec::new();
        image::codecs::png::PngEncoder::new(&mut bytes)
            .write_image(&pixels, w, h, image::ColorType::Rgb8)
            .with_context(|| format!("encoding {}", png.display()))?;
        write_whole("figure", &png, true, &bytes)?;
        Ok(vec![svg, png])
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e:?}");
        root.fill(&WHITE).map_err(err)?;
        let body = root.titled(&self.title, (FAMILY, 22)).map_err(err)?;
        let areas = body.split_evenly((self.panels.len().max(1), 1));
        for (panel, area) in self.panels.iter().zip(areas.iter()) {
            draw_panel(panel, area).map_err(err)?;
        }
        Ok(())
    }
}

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
    let (x_lo, x_hi) = if corner % 2 == 0 {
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

fn draw_panel<DB: DrawingBackend>(
    p: &Panel,
    area: &DrawingArea<DB, Shift>,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let data: Vec<Vec<(f64, f64)>> = p
        .series
        .iter()
        .map(|s| s.points.iter().filter_map(|&pt| transform(p, pt)).collect())
        .collect();
    // A band as a closed outline: along its low edge, back along its high edge.
    let bands: Vec<Vec<(f64, f64)>> = p
        .series
        .iter()
        .map(|s| {
            let low = s.band.iter().map(|&(x, lo, _)| (x, lo));
            let high = s.band.iter().rev().map(|&(x, _, hi)| (x, hi));
            low.chain(high).filter_map(|pt| transform(p, pt)).collect()
        })
        .collect();
    let all = || data.iter().chain(&bands).flatten();
    let (mut x0, mut x1) = range(all().map(|q| q.0), 0.01);
    let (mut y0, mut y1) = range(all().map(|q| q.1), 0.05);
    if p.log_x {
        (x0, x1) = decades(range(all().map(|q| q.0), 0.0));
    }
    if p.log_y {
        (y0, y1) = decades(range(all().map(|q| q.1), 0.0));
    }
    // The legend: the corner whose box covers no data; if none is free, headroom above the
    // data for it (on a log axis, a decade more).
    let legend = p.series.iter().any(|s| !s.name.is_empty());
    let (w, h) = area.dim_in_pixel();
    let plot_w = (w as f64 - 70.0 - 24.0).max(1.0);
    let plot_h = (h as f64 - 42.0 - 24.0 - 22.0).max(1.0);
    let (lw, lh) = legend_px(p);
    let (fw, fh) = ((lw + 10.0) / plot_w, (lh + 10.0) / plot_h);
    let mut corner = if p.legend_left { 1 } else { 0 };
    if legend {
        let norm = |x0: f64, x1: f64, y0: f64, y1: f64| -> Vec<Vec<(f64, f64)>> {
            data.iter()
                .chain(&bands)
                .map(|l| {
                    l.iter()
                        .map(|&(x, y)| ((x - x0) / (x1 - x0), (y - y0) / (y1 - y0)))
                        .collect()
                })
                .collect()
        };
        let lines = norm(x0, x1, y0, y1);
        let cover: Vec<usize> = (0..4).map(|c| covered(&lines, c, fw, fh)).collect();
        if let Some(free) = (0..4).find(|&c| cover[c] == 0) {
            corner = free;
        } else if fh < 0.6 {
            // Grow the top until the data sit below the legend.
            let grow = (y1 - y0) * fh / (1.0 - fh);
            y1 = if p.log_y {
                (y1 + grow).ceil()
            } else {
                y1 + grow
            };
        }
    }
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, (FAMILY, 17))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    // Log axes: a label at each power of ten only (the ticks between stay unlabelled).
    let pow10 = |v: &f64| {
        let r = v.round();
        if (v - r).abs() < 1e-6 {
            decade_label(r as i64)
        } else {
            String::new()
        }
    };
    // `+ 0.0` keeps "-0" off the axis.
    let plain = |v: &f64| format!("{}", (v * 1e4).round() / 1e4 + 0.0);
    let time = p.x_time;
    let x_fmt = move |v: &f64| time.label(*v, x1 - x0).unwrap_or_else(|| plain(v));
    let (log_x, log_y) = (p.log_x, p.log_y);
    let labels = |log: bool, lo: f64, hi: f64, default: usize| {
        if log {
            (hi - lo).round() as usize + 1
        } else {
            default
        }
    };
    let x_label_fmt = |v: &f64| if log_x { pow10(v) } else { x_fmt(v) };
    let y_label_fmt = |v: &f64| if log_y { pow10(v) } else { plain(v) };
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(&p.x_label)
        .y_desc(&p.y_label)
        .label_style((FAMILY, 13))
        .axis_desc_style((FAMILY, 15))
        .x_labels(labels(log_x, x0, x1, 10))
        .y_labels(labels(log_y, y0, y1, 10))
        .x_label_formatter(&x_label_fmt)
        .y_label_formatter(&y_label_fmt)
        .light_line_style(RGBColor(235, 235, 235));
    if log_x {
        mesh.x_max_light_lines(0);
    }
    if log_y {
        mesh.y_max_light_lines(0);
    }
    mesh.draw()?;
    // Minor lines of the log axes at 2…9 × 10^k.
    let minor = RGBColor(225, 225, 225);
    let minors = |lo: f64, hi: f64| -> Vec<f64> {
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
    };
    if log_x {
        for v in minors(x0, x1) {
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(v, y0), (v, y1)],
                minor.stroke_width(1),
            )))?;
        }
    }
    if log_y {
        for v in minors(y0, y1) {
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(x0, v), (x1, v)],
                minor.stroke_width(1),
            )))?;
        }
    }
    for (s, outline) in p.series.iter().zip(&bands) {
        if outline.len() >= 2 {
            let color = PALETTE[s.color % PALETTE.len()];
            chart.draw_series(std::iter::once(Polygon::new(
                outline.clone(),
                color.mix(0.2).filled(),
            )))?;
        }
    }
    for (s, pts) in p.series.iter().zip(data) {
        let color = PALETTE[s.color % PALETTE.len()];
        let style = color.stroke_width(2);
        let anno = if s.dashed {
            chart.draw_series(DashedLineSeries::new(pts.clone(), 6, 4, style))?
        } else {
            chart.draw_series(LineSeries::new(pts.clone(), style))?
        };
        // The swatch in the line's own style: dashed for a dashed line, with its marker. A
        // series without a name (a further piece of a named line) has none.
        let (dashed, markers) = (s.dashed, s.markers);
        if !s.name.is_empty() {
            anno.label(&s.name).legend(move |(x, y)| {
                // Three pieces, joined for a solid line, apart for a dashed one.
                let [a, b, c] = if dashed {
                    [(0, 6), (10, 16), (20, 22)]
                } else {
                    [(0, 8), (8, 16), (16, 22)]
                };
                let piece = |(from, to): (i32, i32)| {
                    PathElement::new(vec![(from, 0), (to, 0)], color.stroke_width(2))
                };
                let dot = if markers {
                    color.filled()
                } else {
                    TRANSPARENT.filled()
                };
                EmptyElement::at((x, y))
                    + piece(a)
                    + piece(b)
                    + piece(c)
                    + Circle::new((11, 0), 4, dot)
            });
        }
        if s.markers {
            chart.draw_series(pts.iter().map(|&q| Circle::new(q, 4, color.filled())))?;
        }
    }
    if legend {
        chart
            .configure_series_labels()
            .label_font((FAMILY, 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(CORNERS[corner].clone())
            .draw()?;
    }
    Ok(())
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

    /// A legend box covers what lies under it, points or the segments between them.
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
