//! The committed Panda URDF gives the same chain as the core's DH table, and
//! bad URDFs are refused with the file and joint named.

use std::path::PathBuf;
use vrb_core::kin::{joint_vec, panda};
use vrb_robot::urdf;

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/robots/panda.urdf")
}

#[test]
fn panda_urdf_matches_the_dh_table() {
    let r = urdf::load(&fixture(), None).unwrap();
    assert_eq!(r.chain.dof(), 7);
    assert_eq!(r.base_link, "panda_link0");
    assert_eq!(r.tip_link, "panda_link8");
    assert_eq!(r.joint_names[6], "panda_joint7");
    let dh = panda();
    for (a, b) in r.chain.limits().iter().zip(dh.limits()) {
        assert_eq!(a, b);
    }
    // Same poses over a sweep of configurations.
    for k in 0..50 {
        let q: Vec<f32> = (0..7)
            .map(|i| ((k * 7 + i) as f32 * 0.37).sin() * 1.5)
            .collect();
        let mut q = q;
        q[3] = -1.5 + 0.5 * q[3] / 1.5;
        q[5] = 1.5 + 0.5 * q[5] / 1.5;
        let qv = joint_vec(&q);
        let (a, b) = (r.chain.fk(&qv).tool, dh.fk(&qv).tool);
        assert!((a.translation.vector - b.translation.vector).norm() < 1e-5);
        assert!(a.rotation.angle_to(&b.rotation) < 1e-5);
    }
}

#[test]
fn fk_report_of_the_zero_pose() {
    let r = urdf::load(&fixture(), None).unwrap();
    let rep = vrb_robot::fk_report(&r.chain, &[0.0; 7]).unwrap();
    // At q = 0 the Panda's flange sits at x = 0.088, z = 0.333 + 0.316 + 0.384 - 0.107.
    assert!((rep.position[0] - 0.088).abs() < 1e-5, "{:?}", rep.position);
    assert!(rep.position[1].abs() < 1e-5);
    assert!((rep.position[2] - 0.926).abs() < 1e-5);
    assert_eq!(rep.jacobian.len(), 6);
    assert_eq!(rep.jacobian[0].len(), 7);
    assert!(!rep.within_limits); // joint 4 at 0 is above its upper limit (-0.0698)
    assert!(vrb_robot::fk_report(&r.chain, &[0.0; 6]).is_err());
}

#[test]
fn bad_urdfs_name_the_problem() {
    let e = urdf::from_str("<robot name='x'><link name='a'/>", None, "x.urdf").unwrap_err();
    assert!(e.to_string().starts_with("x.urdf:"), "{e}");
    let two_roots = "<robot name='x'><link name='a'/><link name='b'/></robot>";
    assert!(matches!(
        urdf::from_str(two_roots, None, "t").unwrap_err(),
        urdf::UrdfError::Root { .. }
    ));
    let floating = r#"<robot name="x"><link name="a"/><link name="b"/>
        <joint name="j" type="floating"><parent link="a"/><child link="b"/></joint></robot>"#;
    let e = urdf::from_str(floating, None, "f.urdf").unwrap_err();
    assert!(e.to_string().contains("\"j\" is floating"), "{e}");
    let bad_lim = r#"<robot name="x"><link name="a"/><link name="b"/>
        <joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/>
        <limit lower="1" upper="-1" effort="1" velocity="1"/></joint></robot>"#;
    let e = urdf::from_str(bad_lim, None, "l.urdf").unwrap_err();
    assert!(e.to_string().contains("joint \"j\""), "{e}");
    let e = urdf::from_str(floating, Some("nope"), "f.urdf").unwrap_err();
    assert!(matches!(e, urdf::UrdfError::UnknownTip { .. }));
}
