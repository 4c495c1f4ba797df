//! The MuJoCo model written from the URDF is the URDF's robot, and it stands on its drives.

use approx::assert_relative_eq;
use capstep_robot::RobotModel;
use capstep_sim::{SensorReadout, World, WorldOptions};
use nalgebra::{Isometry3, Vector3};

fn options(model: &RobotModel) -> WorldOptions {
    WorldOptions {
        timestep_s: 0.001,
        armature: vec![0.1; model.dof_count()],
        friction: 1.0,
        obstacles: Vec::new(),
    }
}

#[test]
fn mjcf_matches_the_urdf_in_mass_com_and_kinematics() {
    let model = RobotModel::builtin().expect("model");
    let mut world = World::new(&model, &options(&model)).expect("world");
    assert_relative_eq!(world.mass(), model.total_mass(), epsilon = 1e-9);
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    let mut rand = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    for _ in 0..50 {
        let q: Vec<f64> = model
            .joints()
            .map(|j| j.lower + rand() * (j.upper - j.lower))
            .collect();
        let pelvis = Isometry3::new(
            Vector3::new(rand() - 0.5, rand() - 0.5, 0.5 + rand()),
            Vector3::new(rand() - 0.5, rand() - 0.5, rand() - 0.5),
        );
        world.set_configuration(&pelvis, &q);
        let stance = model.stance(&pelvis, &q);
        for (l, x) in model.links().iter().zip(&stance) {
            let m = world.body_pose(&l.name).expect("body");
            assert!(
                (m.translation.vector - x.translation.vector).norm() < 1e-9,
                "{}",
                l.name
            );
            assert!(
                (m.rotation.inverse() * x.rotation).angle() < 1e-9,
                "{}",
                l.name
            );
        }
        let com = model.com(&stance);
        let truth = world.truth();
        assert!((Vector3::from(truth.com) - com).norm() < 1e-9);
        let (p, qm) = world.configuration();
        assert!((p.translation.vector - pelvis.translation.vector).norm() < 1e-12);
        assert_eq!(qm, q);
    }
}

#[test]
fn robot_stands_on_position_controlled_joints() {
    let model = RobotModel::builtin().expect("model");
    let mut world = World::new(&model, &options(&model)).expect("world");
    let (pelvis, q0) = capstep_robot::stand(&model, 0.77, 0.11).expect("stand");
    world.set_configuration(&pelvis, &q0);
    let mut s = SensorReadout::default();
    let mut tau = vec![0.0; model.dof_count()];
    let g = 9.81;
    let mut load = Vec::new();
    for k in 0..10_000 {
        world.read_sensors(&mut s);
        for d in 0..tau.len() {
            tau[d] = 3000.0 * (q0[d] - s.q[d]) - 60.0 * s.qd[d];
        }
        world.set_torques(&tau);
        world.step();
        if k >= 9_000 {
            let t = world.truth();
            load.push(t.sole_force[0][2] + t.sole_force[1][2]);
            assert!(!t.other_contact);
        }
    }
    let mean = load.iter().sum::<f64>() / load.len() as f64;
    let weight = model.total_mass() * g;
    assert!(
        (mean - weight).abs() < 0.01 * weight,
        "contact {mean} N vs m g {weight} N"
    );
    let t = world.truth();
    assert!(
        (t.base_position[2] - pelvis.translation.z).abs() < 0.02,
        "pelvis {:?}",
        t.base_position
    );
    // The F/T sensors see the same load the ground carries, less the feet below them.
    world.read_sensors(&mut s);
    let ft = s.ft_force[0][2] + s.ft_force[1][2];
    assert!(ft > 0.9 * weight && ft < weight, "F/T {ft} N");
}

#[test]
fn the_walking_parameters_use_the_urdf_sole() {
    let model = RobotModel::builtin().expect("model");
    let foot = model.link("r_foot").expect("foot");
    let capstep_robot::Shape::Box([x, y, _]) = model.links()[foot].collisions[0].shape else {
        panic!("the sole is a box")
    };
    let p = capstep_common::params::WalkingParams::paper();
    assert_eq!((p.foot.length_m, p.foot.width_m), (x, y));
}
