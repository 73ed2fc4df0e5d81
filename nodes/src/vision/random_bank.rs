//! The weight-free texture net: a seeded random multi-scale conv bank. Random-weight CNNs
//! already describe textures well through their feature statistics (Ustyuzhaninov et al.,
//! "Texture synthesis using shallow convolutional networks with random filters", 2016), so
//! when no VGG16 file is given the texture losses run on this instead; its label says so.
//!
//! Shape: conv 3->32, pool, conv 32->64, pool, then three conv layers of 128 channels on the
//! 1/4 grid (as VGG's relu3_x), whose receptive fields (18, 26, 34 pixels) are the three
//! scales. He-normal weights (std sqrt(2 / fan_in)) keep activations in range with depth;
//! small random biases break the positive homogeneity a bias-free ReLU net would have (which
//! made cosine features blind to contrast). About 6x cheaper than VGG16 to relu3_3.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

use super::conv::Conv3x3;
use super::texture_net::StackNet;

const SHAPE: [(&str, usize, usize, bool); 5] = [
    ("bank1", 3, 32, true),
    ("bank2", 32, 64, true),
    ("bank3_1", 64, 128, false),
    ("bank3_2", 128, 128, false),
    ("bank3_3", 128, 128, false),
];

/// The bank for `seed` (same seed, same weights, on every machine).
pub fn random_bank(seed: u64) -> StackNet {
    let mut rng = Pcg64::seed_from_u64(seed);
    let convs =
        SHAPE.iter().map(|&(name, inputs, outputs, pool)| he_conv(&mut rng, name, inputs, outputs, pool)).collect();
    // RGB 0..1 to -1..1, so the first layer sees zero-mean input.
    let affine = [(0, 2.0, -1.0), (1, 2.0, -1.0), (2, 2.0, -1.0)];
    let label = format!("random conv bank (weight-free fallback, seed {seed}; not VGG16 features)");
    StackNet::new(label, convs, affine, vec![2, 3, 4]).expect("the bank's shape is valid")
}

/// A conv layer with He-normal weights and small uniform biases.
pub(crate) fn he_conv(rng: &mut Pcg64, name: &'static str, inputs: usize, outputs: usize, pool: bool) -> Conv3x3 {
    let std = (2.0 / (inputs * 9) as f64).sqrt();
    let weight = (0..outputs * inputs * 9).map(|_| (normal(rng) * std) as f32).collect();
    let bias = (0..outputs).map(|_| rng.random_range(-0.05f32..0.05)).collect();
    Conv3x3 { name, inputs, outputs, weight, bias, pool }
}

/// A standard normal sample (Box-Muller; rand_distr is not a dependency).
fn normal(rng: &mut Pcg64) -> f64 {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::texture_net::TextureNet;

    #[test]
    fn the_bank_is_seeded_and_labelled_as_the_fallback() {
        let (a, b, c) = (random_bank(7), random_bank(7), random_bank(8));
        assert!(a.label().contains("weight-free fallback") && a.label().contains("not VGG16"), "{}", a.label());
        assert_eq!(a.stride(), 4);
        let img = crate::artifact::Image {
            width: 12,
            height: 8,
            channels: 3,
            data: (0..12 * 8 * 3).map(|i| ((i * 37) % 101) as f32 / 100.0).collect(),
        };
        let (fa, fb, fc) = (a.features(&img).unwrap(), b.features(&img).unwrap(), c.features(&img).unwrap());
        assert_eq!(fa.grid(), (3, 2));
        assert_eq!(fa.layers.len(), 3);
        assert!(fa.layers.iter().all(|t| t.channels == 128));
        assert_eq!(fa.layers, fb.layers, "same seed, same features");
        assert_ne!(fa.layers, fc.layers, "another seed, other features");
        let active = fa.layers.iter().flat_map(|t| &t.data).filter(|&&v| v > 0.0).count();
        assert!(active > 3 * 128 * 6 / 5, "most units are dead: {active} active");
    }
}
