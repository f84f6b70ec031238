//! Range checks for numeric flags, one function per kind of value. Every
//! numeric flag of every command takes one of these as its clap
//! `value_parser`, so a bad value is refused while the arguments are parsed,
//! before any work, exit code 2, with a message that names the flag (clap
//! adds it) and the allowed range:
//!
//! ```text
//! error: invalid value '-1' for '--lr <LR>': must be a finite number > 0
//! ```
//!
//! Which one to use for a new flag:
//!
//! | value | parser | range |
//! |---|---|---|
//! | a count: points, epochs, frames, batch, stride, threads | [`count`] | integer >= 1 |
//! | previous frames K | [`prev_frames`] | 1..=[`MAX_PREV`] |
//! | neighbours per previous frame (`--neighbours`) | [`neighbours`] | 1..=`p2net_temporal::MAX_NEIGHBOURS` |
//! | spatial neighbours (`--spatial`) | [`spatial`] | 0..=`p2net_temporal::MAX_SPATIAL` |
//! | learning rate | [`learning_rate`] | finite, > 0 |
//! | per-epoch decay, other fractions | [`fraction`] | finite, in (0, 1] |
//! | distance, range, extent in metres | [`distance`] | finite, > 0 (f32) |
//! | width or size multiplier | [`multiplier`] | finite, in (0, [`MAX_MULTIPLIER`]] |
//! | a layer width | [`layer_width`] | 1..=[`MAX_LAYER_WIDTH`] |
//! | any other integer range | [`int_in`]`(lo, hi)` | lo..=hi |
//! | a window side (`--search`) | [`odd_in`]`(lo, hi)` | odd, lo..=hi |
//! | any other float range | [`float_in`]`(lo, hi)`, [`f32_in`] | lo..=hi, finite |
//! | a shard of a job array (`--shard I/N`) | `p2net_kitti::Shard`'s `FromStr` | 0 <= I < N |
//!
//! `Option<T>` and list (`value_delimiter`) flags check each value given.

/// The most previous frames a command takes (`--prev`).
pub const MAX_PREV: usize = 16;
/// The largest width or size multiplier (`--width`, `--npoint-scale`).
pub const MAX_MULTIPLIER: f64 = 16.0;
/// The widest hidden layer (`--hidden`).
pub const MAX_LAYER_WIDTH: usize = 65_536;

/// The signature clap takes as a `value_parser`.
pub trait Parser<T>: Fn(&str) -> Result<T, String> + Clone + Send + Sync + 'static {}
impl<T, F: Fn(&str) -> Result<T, String> + Clone + Send + Sync + 'static> Parser<T> for F {}

fn parse_int(s: &str) -> Result<usize, String> {
    s.trim()
        .parse::<usize>()
        .map_err(|_| format!("{s:?} is not a non-negative integer"))
}

fn parse_float(s: &str) -> Result<f64, String> {
    let v = s
        .trim()
        .parse::<f64>()
        .map_err(|_| format!("{s:?} is not a number"))?;
    if !v.is_finite() {
        return Err(format!("{s:?} is not a finite number"));
    }
    Ok(v)
}

/// An integer in `lo..=hi`.
pub fn int_in(lo: usize, hi: usize) -> impl Parser<usize> {
    move |s: &str| {
        let v = parse_int(s)?;
        if (lo..=hi).contains(&v) {
            Ok(v)
        } else {
            Err(format!("must be an integer in {lo}..={hi}"))
        }
    }
}

/// An odd integer in `lo..=hi` (the side of a window with a centre).
pub fn odd_in(lo: usize, hi: usize) -> impl Parser<usize> {
    let parse = int_in(lo, hi);
    move |s: &str| match parse(s) {
        Ok(v) if v % 2 == 1 => Ok(v),
        _ => Err(format!("must be an odd integer in {lo}..={hi}")),
    }
}

/// A finite number in `lo..=hi`.
pub fn float_in(lo: f64, hi: f64) -> impl Parser<f64> {
    move |s: &str| {
        let v = parse_float(s)?;
        if (lo..=hi).contains(&v) {
            Ok(v)
        } else {
            Err(format!("must be a finite number in {lo}..={hi}"))
        }
    }
}

/// [`float_in`] for float32 flags.
pub fn f32_in(lo: f32, hi: f32) -> impl Parser<f32> {
    let parse = float_in(lo as f64, hi as f64);
    move |s: &str| parse(s).map(|v| v as f32)
}

/// A finite number `> 0` (and `<= hi`).
fn positive_up_to(s: &str, hi: f64) -> Result<f64, String> {
    let v = parse_float(s)?;
    if v > 0.0 && v <= hi {
        Ok(v)
    } else if hi >= f32::MAX as f64 {
        Err("must be a finite number > 0".into())
    } else {
        Err(format!("must be a finite number in (0, {hi}]"))
    }
}

/// `--method`: the refiner's methods by name, each described in `--help`.
pub fn method_parser() -> impl clap::builder::TypedValueParser<Value = p2net_refiner::Method> {
    use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
    use p2net_refiner::Method;
    PossibleValuesParser::new(
        Method::ALL.map(|m| PossibleValue::new(m.name()).help(m.description())),
    )
    .map(|name| name.parse::<Method>().expect("one of Method::ALL's names"))
}

/// `--weights best|last`.
pub fn which(s: &str) -> Result<p2net_models::Which, String> {
    s.parse()
}

/// An integer >= 1: points, epochs, frames, batch size, stride, threads.
pub fn count(s: &str) -> Result<usize, String> {
    let v = parse_int(s)?;
    if v >= 1 {
        Ok(v)
    } else {
        Err("must be an integer >= 1".into())
    }
}

/// The number of previous frames K: 1..=MAX_PREV.
pub fn prev_frames(s: &str) -> Result<usize, String> {
    int_in(1, MAX_PREV)(s)
}

/// Neighbours per previous frame in the P²Net feature (1 = the paper).
pub fn neighbours(s: &str) -> Result<usize, String> {
    int_in(1, p2net_temporal::MAX_NEIGHBOURS)(s)
}

/// Nearest other points of the current frame in the feature (0 = the paper).
pub fn spatial(s: &str) -> Result<usize, String> {
    int_in(0, p2net_temporal::MAX_SPATIAL)(s)
}

/// A learning rate: finite, > 0.
pub fn learning_rate(s: &str) -> Result<f64, String> {
    positive_up_to(s, f64::MAX)
}

/// A fraction in (0, 1], such as the per-epoch learning-rate decay.
pub fn fraction(s: &str) -> Result<f64, String> {
    positive_up_to(s, 1.0)
}

/// A distance in metres: finite, > 0.
pub fn distance(s: &str) -> Result<f32, String> {
    let v = positive_up_to(s, f32::MAX as f64)?;
    Ok(v as f32)
}

/// A width or size multiplier: finite, in (0, MAX_MULTIPLIER].
pub fn multiplier(s: &str) -> Result<f64, String> {
    positive_up_to(s, MAX_MULTIPLIER)
}

/// A hidden-layer width: 1..=MAX_LAYER_WIDTH.
pub fn layer_width(s: &str) -> Result<usize, String> {
    int_in(1, MAX_LAYER_WIDTH)(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_kind_accepts_its_range_and_refuses_the_rest() {
        assert_eq!(count("1"), Ok(1));
        assert_eq!(count(" 75000 "), Ok(75_000));
        for bad in ["0", "-1", "1.5", "", "x", "nan"] {
            assert!(count(bad).is_err(), "count accepted {bad:?}");
        }
        assert_eq!(prev_frames("1"), Ok(1));
        assert_eq!(prev_frames("16"), Ok(16));
        let e = prev_frames("17").unwrap_err();
        assert!(e.contains("1..=16"), "{e}");
        assert!(prev_frames("0").is_err());
        assert_eq!(neighbours("1"), Ok(1));
        assert_eq!(neighbours("16"), Ok(16));
        assert_eq!(neighbours("0").unwrap_err(), "must be an integer in 1..=16");
        assert!(neighbours("17").is_err() && neighbours("-1").is_err());
        assert_eq!(spatial("0"), Ok(0));
        assert_eq!(spatial("32"), Ok(32));
        assert_eq!(spatial("33").unwrap_err(), "must be an integer in 0..=32");

        assert_eq!(learning_rate("0.01"), Ok(0.01));
        assert_eq!(learning_rate("1e3"), Ok(1000.0));
        for bad in ["0", "-1", "nan", "NaN", "inf", "-inf", "1e999", "lr"] {
            let e = learning_rate(bad).unwrap_err();
            assert!(e.contains("finite") || e.contains("number"), "{bad}: {e}");
        }
        assert_eq!(
            learning_rate("-1").unwrap_err(),
            "must be a finite number > 0"
        );

        assert_eq!(fraction("1"), Ok(1.0));
        assert_eq!(fraction("0.9"), Ok(0.9));
        for bad in ["0", "1.0001", "-0.5", "nan"] {
            assert!(fraction(bad).is_err(), "fraction accepted {bad:?}");
        }
        assert!(fraction("2").unwrap_err().contains("(0, 1]"));

        assert_eq!(distance("0.5"), Ok(0.5));
        for bad in ["0", "-0.5", "inf", "1e39"] {
            assert!(distance(bad).is_err(), "distance accepted {bad:?}");
        }
        assert_eq!(multiplier("0.25"), Ok(0.25));
        assert_eq!(multiplier("16"), Ok(16.0));
        assert!(multiplier("16.5").is_err() && multiplier("0").is_err());
        assert_eq!(layer_width("128"), Ok(128));
        assert!(layer_width("0").is_err() && layer_width("65537").is_err());

        let odd = odd_in(1, 63);
        assert_eq!(odd("7"), Ok(7));
        for bad in ["0", "4", "65", "-1", "x"] {
            assert_eq!(odd(bad).unwrap_err(), "must be an odd integer in 1..=63");
        }

        let p = int_in(8, 16384);
        assert_eq!(p("8"), Ok(8));
        assert_eq!(p("7").unwrap_err(), "must be an integer in 8..=16384");
        let f = float_in(5.0, 1000.0);
        assert_eq!(f("5"), Ok(5.0));
        assert!(f("4.99").unwrap_err().contains("5..=1000"));
        assert!(f("nan").is_err());
    }
}
