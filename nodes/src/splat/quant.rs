//! Conversions between raw Gaussian parameters and the activated, quantised
//! values compact formats store. Computed in f64 so every platform rounds alike.

use super::SH_C0;

/// Alphas of exactly 0 or 1 would give infinite logits; clamp this far inside.
/// Small enough that encoding the logit again gives back the same byte.
const ALPHA_EPS: f64 = 1e-6;

/// The logistic function, the one copy for every float type (opacity logits to alphas).
pub fn sigmoid<T: num_traits::Float>(x: T) -> T {
    T::one() / (T::one() + (-x).exp())
}

/// Opacity logit for an alpha in 0..=1 (clamped off the asymptotes).
pub fn alpha_to_logit(alpha: f64) -> f32 {
    let a = alpha.clamp(ALPHA_EPS, 1.0 - ALPHA_EPS);
    (a / (1.0 - a)).ln() as f32
}

/// SH DC coefficient for a display colour value (0.5 + SH_C0 * dc = colour).
pub fn color_to_dc(c: f64) -> f32 {
    ((c - 0.5) / SH_C0) as f32
}

pub fn dc_to_color(dc: f32) -> f64 {
    0.5 + SH_C0 * dc as f64
}

/// Round to the nearest byte of `x * 255`, clamped to 0..=255.
pub fn unorm8(x: f64) -> u8 {
    (x * 255.0).round().clamp(0.0, 255.0) as u8
}

/// Round and clamp to a byte.
pub fn to_u8(x: f64) -> u8 {
    x.round().clamp(0.0, 255.0) as u8
}

/// The f32 log-scale whose exp (rounded to f32) is `s`, if one exists near
/// ln(s); else the nearest. With this, scales written from log-scales read
/// back to the same log-scale bits' image, so linear-scale files round-trip.
pub fn linear_to_log_scale(s: f32) -> f32 {
    let guess = (s as f64).ln() as f32;
    if !guess.is_finite() {
        return guess;
    }
    // Try ln(s) first, then its neighbours outwards; keep the first best.
    let (mut up, mut down) = (guess, guess);
    let mut best = guess;
    let mut best_err = (log_to_linear_scale(guess) as f64 - s as f64).abs();
    if best_err == 0.0 {
        return guess;
    }
    for _ in 0..4 {
        up = next_up(up);
        down = next_down(down);
        for l in [up, down] {
            let err = (log_to_linear_scale(l) as f64 - s as f64).abs();
            if err < best_err {
                best = l;
                best_err = err;
            }
        }
        if best_err == 0.0 {
            break;
        }
    }
    best
}

pub fn log_to_linear_scale(l: f32) -> f32 {
    (l as f64).exp() as f32
}

fn next_up(x: f32) -> f32 {
    if x == 0.0 {
        return f32::from_bits(1);
    }
    let b = x.to_bits();
    f32::from_bits(if x > 0.0 { b + 1 } else { b - 1 })
}

fn next_down(x: f32) -> f32 {
    -next_up(-x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bytes_survive_logit_and_dc_round_trips() {
        for b in 0..=255u8 {
            let a = b as f64 / 255.0;
            assert_eq!(unorm8(sigmoid(alpha_to_logit(a) as f64)), b, "alpha byte {b}");
            assert_eq!(unorm8(dc_to_color(color_to_dc(a))), b, "colour byte {b}");
        }
    }

    #[test]
    fn scales_from_log_scales_come_back_exactly() {
        let mut x = 0x1234_5678u32;
        for _ in 0..2000 {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            let l = -12.0 + (x as f32 / u32::MAX as f32) * 16.0;
            let s = log_to_linear_scale(l);
            assert_eq!(log_to_linear_scale(linear_to_log_scale(s)).to_bits(), s.to_bits(), "log-scale {l}");
        }
        assert_eq!(linear_to_log_scale(1.0), 0.0);
    }
}
