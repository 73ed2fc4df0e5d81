//! Which x86 vector extension the f32 tile kernels run on, chosen once per process, so one
//! portable binary uses AVX-512 or AVX2 where the machine has them. Every choice gives the
//! same bytes (raster/blend_x86.rs: no fused multiply-add, the scalar code's operation order
//! per lane, the scalar summation order).

use std::sync::atomic::{AtomicU8, Ordering};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    /// The scalar code of composite.rs (what f64 always runs).
    Scalar,
    /// AVX2 (8 lanes, two per tile row).
    Avx2,
    /// AVX-512 F/BW/DQ/VL (16 lanes, one tile row per vector).
    Avx512,
}

impl Isa {
    pub const ALL: [Isa; 3] = [Isa::Scalar, Isa::Avx2, Isa::Avx512];

    pub fn name(self) -> &'static str {
        match self {
            Isa::Scalar => "scalar",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }

    pub fn from_name(name: &str) -> Option<Isa> {
        Isa::ALL.into_iter().find(|i| i.name() == name)
    }

    /// Whether this machine can run the kernels built for `self`.
    pub fn supported(self) -> bool {
        match self {
            Isa::Scalar => true,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => {
                std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") && bit_ops()
            }
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => {
                std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("fma")
                    && std::arch::is_x86_feature_detected!("avx512bw")
                    && std::arch::is_x86_feature_detected!("avx512dq")
                    && std::arch::is_x86_feature_detected!("avx512vl")
                    && bit_ops()
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The default: the fastest supported (measured in docs/benchmarks.md, issue 9).
    pub fn best() -> Isa {
        [Isa::Avx512, Isa::Avx2].into_iter().find(|i| i.supported()).unwrap_or(Isa::Scalar)
    }
}

/// The scalar bit instructions the tile kernels are also compiled with (popcnt, tzcnt, shlx, lzcnt):
/// every AVX2 CPU has them, but a virtual machine may hide them.
#[cfg(target_arch = "x86_64")]
fn bit_ops() -> bool {
    std::arch::is_x86_feature_detected!("popcnt")
        && std::arch::is_x86_feature_detected!("bmi1")
        && std::arch::is_x86_feature_detected!("bmi2")
        && std::arch::is_x86_feature_detected!("lzcnt")
}

/// 0 = not chosen yet, else 1 + index into `Isa::ALL`.
static CHOSEN: AtomicU8 = AtomicU8::new(0);

/// The kernels in use: [`Isa::best`], unless [`force`] or the environment variable `ICEG_SIMD`
/// (scalar, avx2, avx512; read on first use) chose another.
pub fn active() -> Isa {
    match CHOSEN.load(Ordering::Relaxed) {
        0 => {
            let isa = from_env(std::env::var("ICEG_SIMD").ok().as_deref());
            CHOSEN.store(1 + isa as u8, Ordering::Relaxed);
            isa
        }
        k => Isa::ALL[(k - 1) as usize],
    }
}

/// The choice `ICEG_SIMD` asks for; a name this CPU cannot run, or an unknown one, is reported
/// and replaced by the best.
fn from_env(value: Option<&str>) -> Isa {
    let Some(name) = value.map(str::trim).filter(|v| !v.is_empty()) else {
        return Isa::best();
    };
    match Isa::from_name(name) {
        Some(isa) if isa.supported() => isa,
        Some(isa) => {
            eprintln!("ICEG_SIMD={name}: this CPU cannot run the {} kernels; using {}", isa.name(), Isa::best().name());
            Isa::best()
        }
        None => {
            eprintln!("ICEG_SIMD={name}: unknown (scalar, avx2 or avx512); using {}", Isa::best().name());
            Isa::best()
        }
    }
}

/// Makes every later rasterisation use `isa` (benchmarks compare the paths with this; the
/// output does not depend on it). Errors if this machine cannot run it.
pub fn force(isa: Isa) -> Result<(), String> {
    if !isa.supported() {
        return Err(format!("this CPU cannot run the {} kernels", isa.name()));
    }
    CHOSEN.store(1 + isa as u8, Ordering::Relaxed);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_scalar_always_runs() {
        for isa in Isa::ALL {
            assert_eq!(Isa::from_name(isa.name()), Some(isa));
        }
        assert!(Isa::Scalar.supported());
        assert!(Isa::best().supported());
        assert_eq!(Isa::from_name("sse9"), None);
    }

    #[test]
    fn environment_choice_falls_back_to_the_best() {
        assert_eq!(from_env(None), Isa::best());
        assert_eq!(from_env(Some("")), Isa::best());
        assert_eq!(from_env(Some("sse9")), Isa::best());
        assert_eq!(from_env(Some(" scalar ")), Isa::Scalar);
        for isa in Isa::ALL {
            assert_eq!(from_env(Some(isa.name())), if isa.supported() { isa } else { Isa::best() });
        }
    }
}
