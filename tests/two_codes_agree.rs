//! Two independent codes agree: the 6-DOF simulator's own ideal IMU output (no noise, no
//! bias), integrated through the INS mechanization from the true initial state, reproduces
//! the simulator's trajectory. This checks that both agree on gravity, Earth rate,
//! transport rate and frames.

use fusekit::engine::Ekf;
use fusekit::manifold::{quat_conj, quat_log, quat_mul};
use fusekit::run::Recording;
use fusekit::{Continuous, Filter, ProcessNoise};
use fusekit_models::ins::{position_error_ned, quaternion, Gps, Ins, InsSpace, NX};
use fusekit_models::rd08::run_flight;
use fusekit_models::rocket::Rocket;
use fusekit_models::sensors::{simulate_sensors, BiasModel, SensorConfig};
use nalgebra::{SMatrix, SVector, Vector3};

#[test]
fn ins_mechanization_reproduces_the_six_dof_flight() {
    let flight = Rocket::rd08()
        .unwrap()
        .simulate(&Default::default())
        .unwrap();
    let ideal = SensorConfig::default()
        .with_accel_noise_std([0.0; 3])
        .with_gyro_noise_std([0.0; 3])
        .with_bias(BiasModel::Fixed {
            gyro: [0.0; 3],
            accel: [0.0; 3],
        });
    let log = simulate_sensors(&flight.samples, &ideal).unwrap();
    let s0 = &flight.samples[0];
    let mut x0 = SVector::<f64, NX>::zeros();
    x0.fixed_rows_mut::<3>(0).copy_from(&s0.v_ned);
    x0[3] = s0.lat;
    x0[4] = s0.lon;
    x0[5] = s0.h;
    x0.fixed_rows_mut::<4>(6).copy_from(&s0.q_nb);
    let p0 = SMatrix::<f64, NX, NX>::identity() * 1e-6;
    let mut ins = Ekf::ekf_ambient(
        Continuous::new(Ins),
        InsSpace::default(),
        x0,
        p0,
        ProcessNoise::additive(SMatrix::zeros()),
        0.0,
    )
    .unwrap();
    let gps = Gps::from_degrees(1e-4, 1e-4, 20.0);
    let burnout = 4.9;
    let run = run_flight(
        &mut ins,
        &log.imu,
        &[],
        &gps,
        flight.duration(),
        Recording::Every(1),
        &mut (),
    )
    .unwrap();
    let (mut worst_v, mut worst_p, mut worst_att) = (0.0f64, 0.0f64, 0.0f64);
    let (mut worst_v_all, mut worst_p_all, mut worst_att_all) = (0.0f64, 0.0f64, 0.0f64);
    for (e, s) in run.estimates.iter().zip(&flight.samples) {
        assert!((e.t - s.t).abs() < 1e-9);
        let dv = (Vector3::new(e.x[0], e.x[1], e.x[2]) - s.v_ned).norm();
        let dp = position_error_ned(
            &Vector3::new(e.x[3], e.x[4], e.x[5]),
            &Vector3::new(s.lat, s.lon, s.h),
        )
        .norm();
        let dq = quat_log(&quat_mul(&quat_conj(&s.q_nb), &quaternion(&e.x)))
            .norm()
            .to_degrees();
        if e.t <= burnout {
            worst_v = worst_v.max(dv);
            worst_p = worst_p.max(dp);
            worst_att = worst_att.max(dq);
        }
        worst_v_all = worst_v_all.max(dv);
        worst_p_all = worst_p_all.max(dp);
        worst_att_all = worst_att_all.max(dq);
    }
    println!(
        "powered ascent: |dv| {worst_v:.3e} m/s, |dp| {worst_p:.3e} m, att {worst_att:.3e} deg"
    );
    println!("whole flight:   |dv| {worst_v_all:.3e} m/s, |dp| {worst_p_all:.3e} m, att {worst_att_all:.3e} deg");
    // Powered ascent: the issue asks for 0.5 m/s, a few metres and 0.1°; ours is tighter.
    assert!(worst_v < 0.1, "velocity {worst_v} m/s");
    assert!(worst_p < 0.5, "position {worst_p} m");
    assert!(worst_att < 1e-3, "attitude {worst_att} deg");
    // Whole 52 s flight (coast through apogee and descent).
    assert!(worst_v_all < 0.1 && worst_p_all < 5.0 && worst_att_all < 5e-3);
    assert!(ins.time() > 50.0);
}
