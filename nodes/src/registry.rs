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
        Kind::<kinds::save_json::SaveJson>::shared(),
        Kind::<kinds::show_parts::ShowParts>::shared(),
        Kind::<kinds::show_features::ShowFeatures>::shared(),
        Kind::<kinds::sam_segment::SamSegment>::shared(),
        Kind::<kinds::dino_embed::DinoEmbed>::shared(),
        Kind::<kinds::view_sampler::ViewSampler>::shared(),
        Kind::<kinds::demo_scene::DemoScene>::shared(),
        Kind::<kinds::metrics::Metrics>::shared(),
        Kind::<kinds::exporter::Exporter>::shared(),
        Kind::<kinds::mask_matcher::MaskMatcher>::shared(),
        Kind::<kinds::lift_mask::LiftMask>::shared(),
        Kind::<kinds::merge_assignments::MergeAssignments>::shared(),
        Kind::<kinds::finetune::Finetune>::shared(),
        Kind::<kinds::texture_reformer::TextureReformer>::shared(),
    ]
}

pub fn find(name: &str) -> Option<Arc<dyn NodeKind>> {
    all().into_iter().find(|k| k.name() == name)
}

#[cfg(test)]
mod tests {
    // Here rather than in code_identity.rs: every kind reaches that file, and a reference to
    // this list from it would make each new kind change every other kind's fingerprint.
    #[test]
    fn every_registered_kind_has_its_own_code_fingerprint() {
        let mut seen = std::collections::HashSet::new();
        for kind in super::all() {
            let fp = kind.code_fingerprint();
            assert_eq!(fp.len(), 64, "kind {} has no code fingerprint ({fp})", kind.name());
            assert!(seen.insert(fp), "kind {} shares a fingerprint", kind.name());
        }
        assert_eq!(crate::code_identity::for_type("other_crate::tests::Fake"), crate::code_identity::UNTRACKED);
    }
}
