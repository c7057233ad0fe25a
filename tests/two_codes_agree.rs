//! Two independent codes agree: the 6-DOF simulator's own ideal IMU output (no noise, no
//! bias), integrated through the INS mechanization from the true initial state, reproduces
//! the simulator's trajectory. This checks that both agree on gravity, Earth rate,
//! transport rate and frames: what is left is the error of driving each 10 ms IMU interval
//! with the mean of its two end samples, which the test predicts and subtracts.

use fusekit::engine::Ekf;
use fusekit::manifold::{quat_conj, quat_log, quat_mul, quat_to_dcm};
use fusekit::run::Recording;
use fusekit::{Continuous, Filter, ProcessNoise};
use fusekit_models::earth::normal_gravity;
use fusekit_models::ins::{position_error_ned, quaternion, Gps, Ins, InsSpace, NX};
use fusekit_models::rd08::run_flight;
use fusekit_models::rocket::{Rocket, SimConfig};
use fusekit_models::sensors::{simulate_sensors, BiasModel, SensorConfig};
use nalgebra::{SMatrix, SVector, Vector3};

#[test]
fn ins_mechanization_reproduces_the_six_dof_flight() {
    let rocket = Rocket::rd08().unwrap();
    let truth_step = SimConfig::default().max_step;
    // `SimConfig::default()`'s flight (1 ms RK4, 52 s): the shared fixture flies that
    // configuration at the duration asked for.
    let flight = crate::common::rd08::flight(SimConfig::default().duration);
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
    assert!(ins.time() > 50.0);
    let samples = &flight.samples;
    assert_eq!(run.estimates.len(), samples.len());
    let h = samples[1].t - samples[0].t;

    // Velocity and position. The thrust curve is piecewise linear with a 120 N drop at
    // burnout, and the trapezoid of each interval misses its kinks: the INS accelerates by
    // the mean of the two end samples, the truth by the continuous specific force. Their
    // difference along the body axis is integrated here, once for the velocity and twice
    // for the position, from the curve and the mass model (the axial specific force is held
    // at g·sin(elevation) on the rail until the thrust lifts the vehicle) and rotated to NED.
    let site = &rocket.vehicle().site;
    let g = normal_gravity(s0.lat, s0.h);
    let held = g * site.rail_elevation_deg.to_radians().sin();
    let axial = |t: f64| {
        let f = rocket.thrust_curve().thrust(t) / rocket.mass_properties(t).mass;
        if t < 0.1 {
            f.max(held) // liftoff is at 5 ms
        } else {
            f
        }
    };
    let mut predicted_dv = vec![Vector3::zeros()];
    let mut predicted_dp = vec![Vector3::zeros()];
    for w in samples.windows(2) {
        let (dv, dp) = (
            predicted_dv[predicted_dv.len() - 1],
            predicted_dp[predicted_dp.len() - 1],
        );
        let (mut inner, mut outer) = (0.0, 0.0);
        if w[0].t < rocket.thrust_curve().burnout_time() {
            // Midpoint sub-steps of 10 µs: within 1e-7 m/s across every kink.
            let (n, mean) = (1000, 0.5 * (axial(w[0].t) + axial(w[1].t)));
            let ds = h / n as f64;
            for i in 0..n {
                let a = mean - axial(w[0].t + (i as f64 + 0.5) * ds);
                outer += (inner + 0.5 * a * ds) * ds;
                inner += a * ds;
            }
        }
        let axis = quat_to_dcm(&w[0].q_nb) * Vector3::x();
        predicted_dv.push(dv + axis * inner);
        predicted_dp.push(dp + dv * h + axis * outer);
    }
    // What the prediction leaves out: the rail's lateral reaction, g·cos(elevation), which
    // vanishes at rail exit at an instant inside one interval (the trapezoid is off by at
    // most half of it times h: 4.3 mm/s); the truth's own 1 ms RK4 across the liftoff kink
    // (≤ ḟ δt²/8 = 0.2 mm/s: every knot of the curve lies on its 1 ms grid, where RK4
    // integrates a piecewise-linear force exactly); and ≤ 1 mm/s for the rest: Coriolis on
    // the 4 cm/s error over 47 s (0.3 mm/s), gravity's height gradient on the ≤ 2 m height
    // error (0.15 mm/s), the O(h²) hold error of the smooth aerodynamic forces and the
    // body's rotation within an interval (< 0.1 mm/s).
    let curve = &rocket.vehicle().motor.thrust_curve;
    assert!(curve
        .iter()
        .all(|k| (k[0] / truth_step - (k[0] / truth_step).round()).abs() < 1e-9));
    let liftoff_jerk = (curve[1][1] - curve[0][1])
        / (curve[1][0] - curve[0][0])
        / rocket.mass_properties(0.0).mass;
    let tolerance_v = g * site.rail_elevation_deg.to_radians().cos() * h / 2.0
        + liftoff_jerk * truth_step.powi(2) / 8.0
        + 1e-3;
    // Attitude. The motion is planar (no coning), so the attitude error is the trapezoid's
    // error on the gyro rate, which telescopes to (h²/12)(ω̇(t) − ω̇(0)) in body axes (ω̇
    // from central differences of the truth). It leaves out the transport rate the INS
    // computes from its own velocity error (|δv|/R over the flight) and the rail-exit kink
    // of ω ((h²/8)|Δω̇| with |Δω̇| < 1e-3 rad/s²).
    let exit = samples.iter().position(|s| !s.on_rail).unwrap();
    let rate = |j: usize| (samples[j + 1].omega_ib - samples[j - 1].omega_ib) / (2.0 * h);
    assert!((rate(exit + 1) - rate(exit - 1)).norm() < 1e-3);
    let worst_predicted_dv = predicted_dv.iter().map(|v| v.norm()).fold(0.0, f64::max);
    let tolerance_att =
        (worst_predicted_dv + tolerance_v) / 6.371e6 * flight.duration() + h * h / 8.0 * 1e-3;

    let (mut worst_dv, mut worst_v_residual) = (0.0f64, 0.0f64);
    let (mut worst_att, mut worst_att_residual) = (0.0f64, 0.0f64);
    let (mut worst_dp, mut worst_p_residual) = (0.0f64, 0.0f64);
    for (k, (e, s)) in run.estimates.iter().zip(samples).enumerate() {
        assert!((e.t - s.t).abs() < 1e-9);
        let dv = Vector3::new(e.x[0], e.x[1], e.x[2]) - s.v_ned;
        let residual = (dv - predicted_dv[k]).norm();
        assert!(
            residual < tolerance_v,
            "t = {} s: velocity error {dv:?} m/s, predicted {:?}",
            s.t,
            predicted_dv[k]
        );
        worst_dv = worst_dv.max(dv.norm());
        worst_v_residual = worst_v_residual.max(residual);

        let dp = position_error_ned(
            &Vector3::new(e.x[3], e.x[4], e.x[5]),
            &Vector3::new(s.lat, s.lon, s.h),
        );
        // The velocity's residual integrated.
        let residual = (dp - predicted_dp[k]).norm();
        assert!(
            residual <= tolerance_v * s.t,
            "t = {} s: position error {dp:?} m, predicted {:?}",
            s.t,
            predicted_dp[k]
        );
        worst_dp = worst_dp.max(dp.norm());
        worst_p_residual = worst_p_residual.max(residual);

        let dq = quat_log(&quat_mul(&quat_conj(&s.q_nb), &quaternion(&e.x)));
        if k > 0 && k + 1 < samples.len() {
            let predicted = (rate(k) - rate(1)) * (h * h / 12.0);
            let residual = (dq - predicted).norm();
            assert!(
                residual < tolerance_att,
                "t = {} s: attitude error {dq:?} rad, predicted {predicted:?}",
                s.t
            );
            worst_att_residual = worst_att_residual.max(residual);
        }
        worst_att = worst_att.max(dq.norm());
    }
    println!(
        "52 s flight: |dv| ≤ {worst_dv:.3e} m/s ({worst_v_residual:.1e} after the predicted hold error; tolerance {tolerance_v:.1e}), |dp| ≤ {worst_dp:.3} m ({worst_p_residual:.3} after), attitude ≤ {worst_att:.2e} rad ({worst_att_residual:.1e} after)"
    );
}
