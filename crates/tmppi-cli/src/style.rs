//! What every picture shares: the bundled font, one colour per method, the writing of a
//! figure as PNG and SVG, and how a drawing error reads.
//!
//! Text uses a bundled font (DejaVu Sans, see `assets/`), so no system font library is
//! needed.

use std::sync::Once;

use anyhow::anyhow;
use plotters::prelude::*;
use plotters::style::FontStyle;
use tmppi_learn::method::Method;

/// The bundled font.
const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
/// The family name the pictures use.
pub const FAMILY: &str = "sans-serif";

/// Registers the bundled font once per process.
pub fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        for style in [FontStyle::Normal, FontStyle::Bold] {
            // The bytes are a valid TrueType font shipped with the crate.
            plotters::style::register_font(FAMILY, style, FONT)
                .unwrap_or_else(|_| panic!("the bundled font does not load"));
        }
    });
}

/// Colours of the series without a colour of their own, in order.
const COLOURS: [RGBColor; 7] = [
    RGBColor(40, 90, 200),
    RGBColor(230, 120, 20),
    RGBColor(40, 160, 70),
    RGBColor(180, 40, 40),
    RGBColor(140, 80, 180),
    RGBColor(20, 170, 190),
    RGBColor(120, 120, 120),
];

/// The one colour of each method, the same in every figure (also the map's paths), and
/// distinct for every method; other series take [`COLOURS`] by position.
pub fn colour_of(name: &str, position: usize) -> RGBColor {
    match Method::from_name(name) {
        Ok(method) => {
            let [r, g, b] = method.colour();
            RGBColor(r, g, b)
        }
        Err(_) => COLOURS[position % COLOURS.len()],
    }
}

/// Writes `stem.png` and `stem.svg` with `draw(area, args…)`; a stop request
/// ([`tmppi_learn::interrupt`], the Python module's Ctrl-C) is answered before each file
/// (a picture takes a tenth of a second, an evaluation draws a dozen).
macro_rules! render {
    ($stem:expr, $size:expr, $draw:ident ( $($arg:expr),* )) => {{
        $crate::style::register_font();
        for extension in ["png", "svg"] {
            tmppi_learn::interrupt::check()?;
            let path = $stem.with_extension(extension);
            let tmp = tmppi_learn::files::temporary_picture_path(&$stem, extension);
            let drawn = if extension == "svg" {
                $draw(&SVGBackend::new(&tmp, $size).into_drawing_area(), $($arg),*)
            } else {
                $draw(&BitMapBackend::new(&tmp, $size).into_drawing_area(), $($arg),*)
            };
            let written = drawn.and_then(|()| {
                tmppi_learn::files::rename_durably(&tmp, &path).map_err(anyhow::Error::from)
            });
            if let Err(e) = written {
                let _ = std::fs::remove_file(&tmp);
                return Err(e.context(format!("cannot write {}", path.display())));
            }
        }
        Ok(())
    }};
}
pub(crate) use render;

/// A drawing error as the commands report it.
pub fn drawing_error<E: std::error::Error + Send + Sync>(
    e: DrawingAreaErrorKind<E>,
) -> anyhow::Error {
    anyhow!("drawing failed: {e}")
}
