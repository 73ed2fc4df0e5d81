//! Gram-matrix style distance (Gatys et al. 2015) on a texture net's relu3 layers, for the
//! `texture_gram_after` metric: per layer G = F^T F / n over the n feature cells used (F is
//! n x C), and the distance is |G_render - G_texture|_F / |G_texture|_F averaged over the
//! layers. Relative, so VGG16 (activations in the hundreds) and the random bank read on one
//! scale: 0 is identical second-order statistics, 1 is an error as large as the texture's own
//! Gram matrix.

use anyhow::Result;

use super::matmul::{Strided, matmul};
use super::nnfm::{NnfmTarget, ensure_cells, gather_rows, render_features};
use super::texture_net::TextureNet;
use crate::artifact::Image;

/// G = rows^T rows / n (C x C, row-major) of n rows of `c` features.
pub fn gram_matrix(rows: &[f32], c: usize) -> Vec<f32> {
    let n = rows.len() / c;
    let mut g = vec![0.0f32; c * c];
    if n == 0 {
        return g;
    }
    let f = Strided::row_major(rows, n, c);
    matmul(&mut g, f.t(), f, 1.0 / n as f32);
    g
}

/// Relative Gram distance of `image` (under `mask`, as in [`super::nnfm`]) to `target`.
pub fn gram_distance(net: &dyn TextureNet, target: &NnfmTarget, image: &Image, mask: Option<&[f32]>) -> Result<f64> {
    let (feats, cells) = render_features(net, target, image, mask)?;
    ensure_cells(&cells, image)?;
    let mut total = 0.0f64;
    for (t, tl) in feats.layers.iter().zip(&target.layers) {
        let g = gram_matrix(&gather_rows(t, &cells), tl.channels);
        let (mut diff, mut norm) = (0.0f64, 0.0f64);
        for (a, b) in g.iter().zip(&tl.gram) {
            diff += ((a - b) as f64).powi(2);
            norm += (*b as f64).powi(2);
        }
        total += if norm > 0.0 { (diff / norm).sqrt() } else { diff.sqrt() };
    }
    Ok(total / feats.layers.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::random_bank::random_bank;

    #[test]
    fn gram_matrix_is_the_mean_outer_product() {
        let rows = [1.0, 2.0, 3.0, 0.0, -1.0, 4.0];
        let g = gram_matrix(&rows, 3);
        // ((1,2,3)(1,2,3)^T + (0,-1,4)(0,-1,4)^T) / 2
        let want = [1.0, 2.0, 3.0, 2.0, 5.0, 2.0, 3.0, 2.0, 25.0].map(|v: f32| v / 2.0);
        for (a, b) in g.iter().zip(&want) {
            assert!((a - b).abs() < 1e-6, "{g:?} vs {want:?}");
        }
    }

    #[test]
    fn gram_distance_is_zero_for_the_texture_itself_and_grows_with_difference() {
        let net = random_bank(5);
        let tex = super::super::nnfm::tests::pattern(32, 32, 1);
        let target = NnfmTarget::new(&net, &tex).unwrap();
        assert!(gram_distance(&net, &target, &tex, None).unwrap() < 1e-5);
        let mut flat = Image::new(32, 32, 3);
        flat.data.iter_mut().for_each(|v| *v = 0.5);
        let d_flat = gram_distance(&net, &target, &flat, None).unwrap();
        let d_other = gram_distance(&net, &target, &super::super::nnfm::tests::pattern(32, 32, 2), None).unwrap();
        assert!(d_other < d_flat && d_flat > 0.1, "other pattern {d_other}, flat grey {d_flat}");
    }
}
