//! vrb-plot: PNG line charts (training loss curves, learning curves).
//!
//! Text is drawn with a system TrueType font (DejaVu Sans, which `make setup`
//! installs; another file can be named with `VRB_PLOT_FONT`). Without a font
//! the chart is still drawn, without its labels, and [`Chart::save`] says so.
//! The PNG is written to a temporary file and renamed.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

/// Font files tried, in order, when `VRB_PLOT_FONT` is not set.
pub const FONT_CANDIDATES: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// What can go wrong writing a chart.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)]
pub enum PlotError {
    /// Nothing to draw.
    #[error("{path}: no finite points to plot")]
    Empty {
        /// The chart file.
        path: PathBuf,
    },
    /// Drawing failed.
    #[error("{path}: drawing: {what}")]
    Draw {
        /// The chart file.
        path: PathBuf,
        what: String,
    },
    /// The file could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The chart file.
        path: PathBuf,
        source: std::io::Error,
    },
}

/// One named line.
#[derive(Clone, Debug)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// `(x, y)` points; non-finite ones are skipped.
    pub points: Vec<(f64, f64)>,
}

/// A line chart.
#[derive(Clone, Debug)]
#[allow(missing_docs)]
pub struct Chart {
    pub title: String,
    /// X axis label.
    pub x_label: String,
    /// Y axis label.
    pub y_label: String,
    /// Logarithmic y axis (values must be positive; others are skipped).
    pub log_y: bool,
    pub series: Vec<Series>,
    /// Size in pixels.
    pub size: (u32, u32),
}

/// Whether a font was found and registered (once per process).
fn font_ready() -> bool {
    static READY: OnceLock<bool> = OnceLock::new();
    *READY.get_or_init(|| {
        let candidates: Vec<PathBuf> = match std::env::var_os("VRB_PLOT_FONT") {
            Some(p) => vec![PathBuf::from(p)],
            None => FONT_CANDIDATES.iter().map(PathBuf::from).collect(),
        };
        candidates.iter().any(|p| {
            let Ok(bytes) = std::fs::read(p) else {
                return false;
            };
            // plotters keeps fonts for the process's lifetime.
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            register_font("sans-serif", FontStyle::Normal, bytes).is_ok()
        })
    })
}

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

impl Chart {
    /// A chart of `size` pixels with no lines yet.
    pub fn new(title: &str, x_label: &str, y_label: &str) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            log_y: false,
            series: Vec::new(),
            size: (800, 500),
        }
    }

    fn finite(&self, s: &Series) -> Vec<(f64, f64)> {
        s.points
            .iter()
            .copied()
            .filter(|(x, y)| x.is_finite() && y.is_finite() && (!self.log_y || *y > 0.0))
            .collect()
    }

    /// The axes' ranges over `pts`: x widened to 1 when flat, y padded by
    /// 5 % (by a factor 1.2 on a log axis).
    fn ranges(&self, pts: &[(f64, f64)]) -> ((f64, f64), (f64, f64)) {
        let (mut x0, mut x1, mut y0, mut y1) = pts.iter().fold(
            (
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
            ),
            |(a, b, c, d), &(x, y)| (a.min(x), b.max(x), c.min(y), d.max(y)),
        );
        if x1 <= x0 {
            x0 -= 0.5;
            x1 += 0.5;
        }
        if self.log_y {
            (y0, y1) = (y0 / 1.2, y1 * 1.2);
        } else {
            let pad = ((y1 - y0) * 0.05).max(1e-9);
            (y0, y1) = (y0 - pad, y1 + pad);
        }
        ((x0, x1), (y0, y1))
    }

    /// Draws into an RGB8 buffer; returns whether labels were drawn.
    pub fn render(&self, path: &Path) -> Result<(image::RgbImage, bool), PlotError> {
        let pts: Vec<(f64, f64)> = self.series.iter().flat_map(|s| self.finite(s)).collect();
        if pts.is_empty() {
            return Err(PlotError::Empty { path: path.into() });
        }
        let ((x0, x1), (y0, y1)) = self.ranges(&pts);
        let text = font_ready();
        let (w, h) = self.size;
        let mut buf = vec![255u8; (w * h * 3) as usize];
        let err = |e: &dyn std::fmt::Display| PlotError::Draw {
            path: path.into(),
            what: e.to_string(),
        };
        {
            let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
            root.fill(&WHITE).map_err(|e| err(&e))?;
            let mut b = ChartBuilder::on(&root);
            b.margin(15);
            if text {
                b.caption(&self.title, ("sans-serif", 22))
                    .x_label_area_size(45)
                    .y_label_area_size(70);
            }
            macro_rules! draw_lines {
                ($chart:expr) => {{
                    let mut chart = $chart;
                    let mut mesh = chart.configure_mesh();
                    if text {
                        mesh.x_desc(&self.x_label)
                            .y_desc(&self.y_label)
                            .y_label_formatter(&|v| tick_label(*v));
                    } else {
                        mesh.disable_x_axis().disable_y_axis();
                    }
                    mesh.draw().map_err(|e| err(&e))?;
                    for (i, s) in self.series.iter().enumerate() {
                        let c = PALETTE[i % PALETTE.len()];
                        let drawn = chart
                            .draw_series(LineSeries::new(self.finite(s), c.stroke_width(2)))
                            .map_err(|e| err(&e))?;
                        if text {
                            drawn.label(&s.label).legend(move |(x, y)| {
                                PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                            });
                        }
                    }
                    if text {
                        chart
                            .configure_series_labels()
                            .background_style(WHITE.mix(0.8))
                            .border_style(BLACK)
                            .draw()
                            .map_err(|e| err(&e))?;
                    }
                }};
            }
            if self.log_y {
                draw_lines!(
                    b.build_cartesian_2d(x0..x1, (y0..y1).log_scale())
                        .map_err(|e| err(&e))?
                );
            } else {
                draw_lines!(b.build_cartesian_2d(x0..x1, y0..y1).map_err(|e| err(&e))?);
            }
            root.present().map_err(|e| err(&e))?;
        }
        let img = image::RgbImage::from_raw(w, h, buf).ok_or_else(|| PlotError::Draw {
            path: path.into(),
            what: "buffer size".into(),
        })?;
        Ok((img, text))
    }

    /// Renders and writes the PNG (temporary file, then rename); returns
    /// whether labels were drawn (false when no font was found).
    pub fn save(&self, path: &Path) -> Result<bool, PlotError> {
        let (img, text) = self.render(path)?;
        let io = |source| PlotError::Io {
            path: path.into(),
            source,
        };
        let mut png = std::io::Cursor::new(Vec::new());
        img.write_to(&mut png, image::ImageFormat::Png)
            .map_err(|e| PlotError::Draw {
                path: path.into(),
                what: e.to_string(),
            })?;
        vrb_durable::write_atomic(path, png.get_ref()).map_err(io)?;
        Ok(text)
    }
}

/// An axis value with three significant digits and no float noise
/// (log-scale ticks such as 0.6000000000000001 read 0.6).
fn tick_label(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let mag = v.abs().log10().floor() as i32;
    if !(-3..6).contains(&mag) {
        return format!("{v:.2e}");
    }
    let decimals = (2 - mag).max(0) as usize;
    let s = format!("{v:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn tick_labels_carry_no_float_noise() {
        assert_eq!(super::tick_label(0.6000000000000001), "0.6");
        assert_eq!(super::tick_label(0.30000000000000004), "0.3");
        assert_eq!(super::tick_label(12.5), "12.5");
        assert_eq!(super::tick_label(1500.0), "1500");
        assert_eq!(super::tick_label(0.0001234), "1.23e-4");
    }

    use super::*;

    #[test]
    fn draws_lines_and_refuses_empty_charts() {
        let dir_guard = tempfile::tempdir().unwrap();
        let dir = dir_guard.path().to_path_buf();
        let path = dir.join("loss.png");
        let mut c = Chart::new("loss", "epoch", "loss");
        c.log_y = true;
        c.series.push(Series {
            label: "train".into(),
            points: (1..=20).map(|e| (e as f64, 1.0 / e as f64)).collect(),
        });
        c.series.push(Series {
            label: "held-out".into(),
            points: vec![(1.0, f64::NAN), (2.0, 0.8), (3.0, 0.0)],
        });
        c.save(&path).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (800, 500));
        let blue = img.pixels().filter(|p| p.0 == [31, 119, 180]).count();
        assert!(blue > 200, "the train line: {blue} px");
        assert!(!dir.join("loss.png.partial").exists());
        let empty = Chart::new("x", "x", "y");
        assert!(matches!(
            empty.save(&dir.join("e.png")),
            Err(PlotError::Empty { .. })
        ));
    }
}
