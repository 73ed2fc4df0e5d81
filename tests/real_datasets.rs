//! Loaders on the real datasets in ../shared/data (run by .ci/run). The data folder is
//! taken from ICEG_SHARED_DATA; a missing folder fails these tests.

use std::path::PathBuf;

use iceg_nodes::camera::{DatasetOptions, open_dataset};

fn data() -> PathBuf {
    let dir = std::env::var_os("ICEG_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data")));
    assert!(dir.is_dir(), "shared data folder {} is missing (set ICEG_SHARED_DATA)", dir.display());
    dir
}

#[test]
#[ignore = "needs ../shared/data; run by .ci/run"]
fn lego_loads_25_views_800x800_looking_at_the_origin() {
    let ds = open_dataset(&data().join("lego"), &DatasetOptions::default()).unwrap();
    assert_eq!(ds.views.len(), 25);
    assert_eq!(ds.views[0].name, "r_0");
    assert!(ds.warnings.is_empty(), "{:?}", ds.warnings);
    for v in &ds.views {
        let c = &v.camera;
        assert_eq!((c.width, c.height), (800, 800));
        assert!((c.fx - 1111.1110311937682).abs() < 1e-6, "fx {}", c.fx);
        assert_eq!((c.cx, c.cy), (400.0, 400.0));
        // The synthetic cameras aim at the object at the origin.
        let [u, w] = c.project([0.0; 3]).expect("origin in front");
        assert!((u - 400.0).abs() < 40.0 && (w - 400.0).abs() < 40.0, "{}: origin at ({u}, {w})", v.name);
        let img = v.image.as_ref().unwrap();
        assert_eq!((img.width, img.height, img.channels), (800, 800, 3));
    }
    // White background: the top-left corner is empty in r_0.
    assert_eq!(ds.views[0].image.as_ref().unwrap().pixel(0, 0), &[1.0, 1.0, 1.0]);
    let quarter = open_dataset(&data().join("lego"), &DatasetOptions { downscale: 4, ..Default::default() }).unwrap();
    assert_eq!(quarter.views[3].camera, ds.views[3].camera.scaled(4));
    assert_eq!(quarter.views[3].image.as_ref().map(|i| (i.width, i.height)), Some((200, 200)));
}

#[test]
#[ignore = "needs ../shared/data; run by .ci/run"]
fn fox_loads_with_distortion_warning_and_names_missing_frames() {
    let fox = data().join("fox");
    let cams_only = DatasetOptions { load_images: false, ..Default::default() };
    let ds = open_dataset(&fox.join("transforms_present.json"), &cams_only).unwrap();
    assert_eq!(ds.views.len(), 50);
    let c = &ds.views[0].camera;
    assert_eq!((c.width, c.height, c.fx, c.fy, c.cx, c.cy), (1080, 1920, 1375.52, 1374.49, 554.558, 965.268));
    assert_eq!(ds.views[0].name, "0001");
    assert!(ds.warnings.iter().any(|w| w.contains("distortion")), "{:?}", ds.warnings);

    let small =
        open_dataset(&fox.join("transforms_present.json"), &DatasetOptions { downscale: 8, ..Default::default() })
            .unwrap();
    assert_eq!(small.views.len(), 50);
    assert!(small.views.iter().all(|v| v.image.as_ref().is_some_and(|i| (i.width, i.height) == (135, 240))));
    assert_eq!(small.views[7].camera, ds.views[7].camera.scaled(8));

    // The original transforms.json lists 67 frames, 17 of them not on disk: an error when
    // images are wanted, skipped on request; cameras alone need no files (w, h are given).
    let e = format!("{:#}", open_dataset(&fox, &DatasetOptions { downscale: 8, ..Default::default() }).unwrap_err());
    assert!(e.contains("transforms.json") && e.contains("images/") && e.contains("not found"), "{e}");
    let skipped = open_dataset(&fox, &DatasetOptions { skip_missing: true, ..cams_only.clone() }).unwrap();
    assert_eq!(skipped.views.len(), 50);
    assert_eq!(skipped.warnings.iter().filter(|w| w.contains("skipped")).count(), 17);
    assert_eq!(open_dataset(&fox, &cams_only).unwrap().views.len(), 67);
}

#[test]
#[ignore = "needs ../shared/data; run by .ci/run"]
fn tiny_dataset_uses_per_frame_fl_x_over_camera_angle() {
    let ds = open_dataset(&data().join("tiny_dataset"), &DatasetOptions::default()).unwrap();
    assert_eq!(ds.views.len(), 1);
    let c = &ds.views[0].camera;
    assert_eq!((c.width, c.height, c.fx, c.fy, c.cx, c.cy), (50, 50, 50.0, 50.0, 25.0, 25.0));
    // Its init cloud (xyz + uchar rgba) reads as points for training initialisation.
    let pts = iceg_nodes::camera::points_ply::read_points_ply(&data().join("tiny_dataset/init.ply")).unwrap();
    assert_eq!((pts.xyz.len(), pts.rgb.len()), (100, 100));
    assert!(pts.rgb.iter().flatten().all(|v| (0.0..=1.0).contains(v)));
}

#[test]
#[ignore = "needs ../shared/data; run by .ci/run"]
fn orbit_views_frame_a_real_scene() {
    use iceg_nodes::camera::Bounds;
    use iceg_nodes::kinds::orbit_views::{OrbitViews, OrbitViewsParams};
    use iceg_nodes::node::{Inputs, NoProgress, Node, RunContext};
    use iceg_nodes::{Artifact, splat};

    let (g, _) = splat::io::read(&data().join("splats/biker.spz")).unwrap();
    let params: OrbitViewsParams = serde_json::from_str(r#"{"count": 8, "width": 96, "height": 64}"#).unwrap();
    let bounds = Bounds::from_points_trimmed(&g.means, params.trim).unwrap();
    let mut inputs = Inputs::default();
    inputs.insert("splat", std::sync::Arc::new(Artifact::Splat(g)));
    let dir = tempfile::tempdir().unwrap();
    let ctx = RunContext { progress: &NoProgress, scratch: dir.path(), upstream: &[] };
    let out = OrbitViews::run(&params, &inputs, &ctx).unwrap();
    let Some(Artifact::ViewSet(views)) = out.map.get("views") else { panic!("no views") };
    assert_eq!(views.len(), 8);
    for v in views {
        for corner in 0..8 {
            let p = [0, 1, 2].map(|a| if corner >> a & 1 == 1 { bounds.max[a] } else { bounds.min[a] });
            let [u, w] = v.camera.project(p).expect("corner in front");
            assert!((0.0..96.0).contains(&u) && (0.0..64.0).contains(&w), "{}: corner at ({u}, {w})", v.name);
        }
    }
}
