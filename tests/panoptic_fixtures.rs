//! Integration tests on the real CMU Panoptic sample files in tests/fixtures/panoptic
//! (sequence 160906_band1: the full rig calibration and 20 skeleton frames).

use active_pose::algo::rig::{Camera, Rig};
use active_pose::algo::skeleton::JOINTS;
use active_pose::io::panoptic::{
    CalibratedCamera, load_body_frame, load_body_sequence, load_calibration,
};
use nalgebra::Vector3;
use std::path::PathBuf;
use std::process::Command;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/panoptic/160906_band1")
}

fn calibration() -> Vec<CalibratedCamera> {
    load_calibration(&fixtures().join("calibration_160906_band1.json")).unwrap()
}

fn hd_rig() -> Rig {
    Rig::from_calibration(&calibration(), "hd").unwrap()
}

fn bodies_dir() -> PathBuf {
    fixtures().join("hdPose3d_stage1_coco19")
}

/// Index of the lAnkle joint.
const L_ANKLE: usize = 8;

#[test]
fn calibration_loads_every_camera_type() {
    let cams = calibration();
    assert_eq!(cams.len(), 520);
    let count = |kind: &str| cams.iter().filter(|c| c.kind == kind).count();
    assert_eq!(
        (count("hd"), count("vga"), count("kinect-color")),
        (31, 479, 10)
    );
    let hd: Vec<_> = cams.iter().filter(|c| c.kind == "hd").collect();
    assert!(
        hd.iter()
            .all(|c| (c.width, c.height, c.panel) == (1920, 1080, 0))
    );
    assert_eq!(hd[3].name, "00_03");
    assert_eq!(hd[3].node, 3);
}

#[test]
fn hd_rig_has_31_cameras_on_a_275_cm_sphere() {
    let rig = hd_rig();
    assert_eq!(rig.len(), 31);
    let s = rig.sphere();
    assert!(
        (s.radius_mm - 2750.0).abs() <= 50.0,
        "radius {} mm",
        s.radius_mm
    );
    let expect = Vector3::new(20.0, -1355.0, 0.0);
    assert!(
        (s.centre_mm - expect).norm() < 20.0,
        "centre {:?} mm",
        s.centre_mm
    );
}

#[test]
fn hd_rig_elevations_span_about_minus_13_to_48_degrees() {
    let (lo, hi) = hd_rig().elevation_range();
    let (lo, hi) = (lo.to_degrees(), hi.to_degrees());
    assert!((-16.0..=-10.0).contains(&lo), "min elevation {lo}");
    assert!((45.0..=51.0).contains(&hi), "max elevation {hi}");
}

#[test]
fn every_frame_has_the_same_three_people() {
    let seq = load_body_sequence(&bodies_dir()).unwrap();
    let frames: Vec<u32> = seq.iter().map(|(n, _)| *n).collect();
    assert_eq!(frames, (168..=187).collect::<Vec<_>>());
    for (n, frame) in &seq {
        let ids: Vec<i64> = frame.bodies.iter().map(|b| b.id).collect();
        assert_eq!(ids, vec![0, 1, 2], "frame {n}");
    }
    let dt = seq[19].1.univ_time_ms - seq[0].1.univ_time_ms;
    assert!((dt / 19.0 - 33.37).abs() < 0.1, "{dt}");
}

#[test]
fn joints_are_in_millimetres_and_missing_joints_are_nan() {
    let frame = load_body_frame(&bodies_dir().join("body3DScene_00000168.json")).unwrap();
    let body = &frame.bodies[0];
    // Neck of body 0 in frame 168: (124.136, -105.991, -30.2854) cm in the file.
    let neck = body.pose.joints[0];
    assert!(
        (neck - Vector3::new(1241.36, -1059.91, -302.854)).norm() < 0.01,
        "{neck:?}"
    );
    assert!(!body.pose.has(L_ANKLE) && body.confidence[L_ANKLE] < 0.0);
    assert_eq!(body.pose.present(), JOINTS - 1);
}

#[test]
fn visible_joints_project_inside_the_cameras_that_face_them() {
    let rig = hd_rig();
    let frame = load_body_frame(&bodies_dir().join("body3DScene_00000168.json")).unwrap();
    let facing = 15f64.to_radians().cos();
    for body in &frame.bodies {
        let mut checked = 0;
        for j in (0..JOINTS).filter(|&j| body.confidence[j] > 0.0) {
            let p = body.pose.joints[j].cast::<f64>();
            for cam in rig.cameras() {
                let to_joint = (p - cam.centre_mm).normalize();
                if cam.optical_axis().dot(&to_joint) < facing {
                    continue;
                }
                let px = cam.project(&p).unwrap();
                assert!(
                    cam.in_image(&px),
                    "body {} joint {j} camera {}: {px:?}",
                    body.id,
                    cam.name
                );
                checked += 1;
            }
        }
        assert!(checked > 0, "no camera faces body {}", body.id);
    }
}

#[test]
fn rig_cameras_see_the_sphere_centre() {
    let rig = hd_rig();
    let c = rig.sphere().centre_mm;
    for cam in rig.cameras() {
        let px = cam.project(&c).unwrap();
        assert!(cam.in_image(&px), "{}: {px:?}", cam.name);
    }
}

#[test]
fn nearest_camera_round_trips_for_every_rig_camera() {
    let rig = hd_rig();
    for i in 0..rig.len() {
        assert_eq!(
            rig.nearest_camera(rig.angles(i)),
            i,
            "{}",
            rig.cameras()[i].name
        );
    }
}

#[test]
fn built_in_rig_equals_the_fixture_rig() {
    assert_eq!(Rig::panoptic_hd(), hd_rig());
}

#[test]
fn free_camera_at_a_rig_camera_sees_the_sphere_centre_at_the_image_centre() {
    let rig = hd_rig();
    let target = rig.sphere().centre_mm;
    for template in rig.cameras() {
        let cam = Camera::look_at("free", template.centre_mm, target, -Vector3::y(), template);
        let px = cam.project(&target).unwrap();
        let principal = nalgebra::Vector2::new(template.k[(0, 2)], template.k[(1, 2)]);
        assert!((px - principal).norm() < 1e-6, "{}: {px:?}", template.name);
        let image_centre =
            nalgebra::Vector2::new(f64::from(cam.width), f64::from(cam.height)) / 2.0;
        assert!(
            (px - image_centre).norm() < 50.0,
            "{}: {px:?}",
            template.name
        );
        // The free camera is upright: the rig camera's and its optical axes agree to
        // within the rig's aiming error, and world up appears up in its image.
        assert!(cam.optical_axis().dot(&template.optical_axis()) > 0.9);
        let above = cam.project(&(target - Vector3::y() * 100.0)).unwrap();
        assert!(above.y < px.y);
    }
}

fn cli() -> Command {
    Command::new(env!("CARGO_BIN_EXE_active-pose"))
}

#[test]
fn rig_subcommand_prints_the_json_summary() {
    let out = cli()
        .args(["rig", "--json"])
        .arg(fixtures().join("calibration_160906_band1.json"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["camera_count"], 31);
    assert_eq!(v["cameras"][17]["name"], "00_17");
}

#[test]
fn rig_subcommand_names_the_file_and_the_types_on_a_bad_type() {
    let path = fixtures().join("calibration_160906_band1.json");
    let out = cli()
        .args(["rig", "--type", "thermal"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("calibration_160906_band1.json") && err.contains("hd (31)"),
        "{err}"
    );
}

#[test]
fn bodies_subcommand_summarises_the_sequence() {
    let out = cli()
        .args(["panoptic", "bodies", "--json"])
        .arg(bodies_dir())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["frames"], 20);
    assert_eq!(v["people"].as_array().unwrap().len(), 3);
    assert_eq!(v["missing_per_joint"][L_ANKLE]["joint"], "lAnkle");
    assert!(v["missing_per_joint"][L_ANKLE]["missing"].as_u64().unwrap() >= 1);
}

#[test]
fn bodies_subcommand_fails_on_a_file_with_nobody() {
    let dir = std::env::temp_dir().join(format!("active-pose-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("body3DScene_00000001.json");
    std::fs::write(&path, r#"{"univTime": 1.0, "bodies": []}"#).unwrap();
    let out = cli()
        .args(["panoptic", "bodies"])
        .arg(&path)
        .output()
        .unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no person in") && err.contains("body3DScene_00000001.json"),
        "{err}"
    );
}
