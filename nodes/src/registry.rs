//! Every node kind, in one list a reader can scan.

use crate::kinds;
use std::sync::Arc;

use crate::node::{Kind, NodeKind};

pub fn all() -> Vec<Arc<dyn NodeKind>> {
    vec![
        Kind::<kinds::load_image::LoadImage>::shared(),
        Kind::<kinds::resize::Resize>::shared(),
        Kind::<kinds::hsv_recolor::HsvRecolor>::shared(),
        Kind::<kinds::save_image::SaveImage>::shared(),
        Kind::<kinds::save_images::SaveImages>::shared(),
        Kind::<kinds::load_views::LoadViews>::shared(),
        Kind::<kinds::orbit_views::OrbitViews>::shared(),
        Kind::<kinds::sample_views::SampleViews>::shared(),
        Kind::<kinds::render_views::RenderViews>::shared(),
        Kind::<kinds::load_splat::LoadSplat>::shared(),
        Kind::<kinds::save_splat::SaveSplat>::shared(),
        Kind::<kinds::train::Train>::shared(),
        Kind::<kinds::mask_matcher::MaskMatcher>::shared(),
        Kind::<kinds::lift_mask::LiftMask>::shared(),
        Kind::<kinds::merge_assignments::MergeAssignments>::shared(),
        Kind::<kinds::finetune::Finetune>::shared(),
    ]
}

pub fn find(name: &str) -> Option<Arc<dyn NodeKind>> {
    all().into_iter().find(|k| k.name() == name)
}
