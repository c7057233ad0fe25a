//! The INS and GPS models on their own: conformance (autodiff vs finite differences, ⊞/⊟
//! laws) and physics checks that need no simulator.

use fusekit::testing::{
    check_measurement_model, check_process_model, check_state_space, Tolerance,
};
use fusekit::{MeasurementModel, ProcessModel};
use fusekit_models::earth::{dcm_body_to_ned, earth_rate_ned, euler_to_quat, normal_gravity};
use fusekit_models::ins::{wrap_pi, Gps, Ins, InsSpace, NE, NU, NX};
use nalgebra::{SVector, Vector3};

fn state(
    lat: f64,
    h: f64,
    v: [f64; 3],
    rpy: (f64, f64, f64),
    bg: f64,
    ba: f64,
) -> SVector<f64, NX> {
    let q = euler_to_quat(rpy.0, rpy.1, rpy.2);
    let mut x = SVector::<f64, NX>::zeros();
    x.fixed_rows_mut::<3>(0).copy_from_slice(&v);
    x[3] = lat;
    x[4] = -45.86f64.to_radians();
    x[5] = h;
    x.fixed_rows_mut::<4>(6).copy_from(&q);
    for k in 0..3 {
        x[10 + k] = bg * (k as f64 + 1.0);
        x[13 + k] = ba * (1.0 - k as f64);
    }
    x
}

/// States and inputs along a plausible flight: pad, boost, coast, near apogee.
fn samples() -> Vec<(SVector<f64, NX>, SVector<f64, NU>, f64)> {
    let lat = -23.21f64.to_radians();
    let u = |g: [f64; 3], f: [f64; 3]| {
        SVector::<f64, NU>::from_column_slice(&[g[0], g[1], g[2], f[0], f[1], f[2]])
    };
    vec![
        (
            state(
                lat,
                641.0,
                [0.0; 3],
                (0.0, 85f64.to_radians(), 0.17),
                0.0,
                0.0,
            ),
            u([1e-5, 2e-5, -3e-5], [9.78, 0.0, -0.85]),
            0.0,
        ),
        (
            state(
                lat,
                900.0,
                [40.0, 8.0, -250.0],
                (0.01, 84f64.to_radians(), 0.18),
                1e-3,
                0.1,
            ),
            u([0.0, -0.02, 0.001], [110.0, 0.5, -0.3]),
            2.0,
        ),
        (
            state(
                lat + 1e-3,
                2500.0,
                [60.0, 11.0, -90.0],
                (0.0, 60f64.to_radians(), 0.18),
                2e-3,
                -0.1,
            ),
            u([0.0, -0.1, 0.0], [-6.0, 0.1, 0.2]),
            15.0,
        ),
        (
            state(
                lat + 2e-3,
                3050.0,
                [70.0, 12.0, 1.0],
                (0.0, 5f64.to_radians(), 0.2),
                2e-3,
                0.15,
            ),
            u([0.0, -0.45, 0.01], [-0.5, 0.0, 0.3]),
            26.0,
        ),
    ]
}

#[test]
fn ins_process_model_passes_the_conformance_suite() {
    let report = check_process_model(&Ins, &samples(), Tolerance::default()).unwrap();
    assert_eq!(report.samples, 4);
    assert!(report.worst_state_jacobian_error < 1e-4, "{report:?}");
}

#[test]
fn gps_model_passes_the_conformance_suite() {
    let gps = Gps::from_degrees(1e-4, 1e-4, 20.0);
    let xs: Vec<_> = samples().into_iter().map(|s| s.0).collect();
    check_measurement_model(&gps, &xs, Tolerance::default()).unwrap();
    assert!((gps.noise()[(0, 0)].sqrt() - 1e-4f64.to_radians()).abs() < 1e-20);
    assert_eq!(gps.noise()[(2, 2)], 400.0);
}

#[test]
fn ins_state_space_laws_hold() {
    let mut pts = Vec::new();
    for (i, (x, _, _)) in samples().into_iter().enumerate() {
        let d = SVector::<f64, NE>::from_fn(|r, _| 1e-3 * ((r * 7 + i * 3) % 11) as f64 - 5e-3);
        pts.push((x, d));
        pts.push((x, d * 200.0)); // a 1-rad-class attitude correction
    }
    check_state_space(
        &InsSpace::default(),
        &pts,
        Tolerance {
            abs: 1e-9,
            rel: 0.0,
        },
    )
    .unwrap();
}

/// At rest on the ellipsoid with an ideal IMU (gyro = Earth rate, accelerometer = −g, in
/// body axes), the mechanization must stay at rest: every derivative vanishes.
#[test]
fn ideal_imu_at_rest_keeps_the_ins_at_rest() {
    let lat = -23.211323f64.to_radians();
    let h = 641.2032;
    let x = state(
        lat,
        h,
        [0.0; 3],
        (0.0, 85f64.to_radians(), 10f64.to_radians()),
        0.0,
        0.0,
    );
    let c_bn = dcm_body_to_ned(&fusekit_models::ins::quaternion(&x));
    let gyro = c_bn.transpose() * earth_rate_ned(lat);
    let accel = c_bn.transpose() * Vector3::new(0.0, 0.0, -normal_gravity(lat, h));
    let u = SVector::<f64, NU>::from_column_slice(&[
        gyro[0], gyro[1], gyro[2], accel[0], accel[1], accel[2],
    ]);
    let dx = Ins.derivative(&x, &u, 0.0);
    assert!(dx.amax() < 1e-15, "derivative at rest: {dx}");
}

#[test]
fn vertical_channel_is_unstable_without_aiding() {
    // ∂ḣ-dynamics: ∂v̇_D/∂h = ∂g/∂h < 0, so δh grows (ḣ = −v_D): the vertical channel
    // diverges, as the paper's section 5 explains.
    let (x, u, t) = samples()[0];
    let f = fusekit::autodiff::state_jacobian(&Ins, &x, &u, t);
    assert!(
        f[(2, 5)] < -3e-6 && f[(2, 5)] > -3.2e-6,
        "∂v̇_D/∂h = {}",
        f[(2, 5)]
    );
    assert_eq!(f[(5, 2)], -1.0);
}

#[test]
fn longitude_residual_wraps() {
    assert!((wrap_pi(2.0 * std::f64::consts::PI + 0.1) - 0.1).abs() < 1e-12);
    let gps = Gps::from_degrees(1e-4, 1e-4, 20.0);
    let r = gps.residual(
        &SVector::<f64, 3>::new(0.0, 3.0, 0.0),
        &SVector::<f64, 3>::new(0.0, -3.0, 0.0),
    );
    assert!((r[1] - (6.0 - std::f64::consts::TAU)).abs() < 1e-12);
}

/// The engines run the model's dual pass and its RK4 steps SIMD-dispatched (AVX2 where
/// the CPU has it): the same operations in the same order (no fused multiply-add), so the
/// same bits as the baseline build's code. Checked here against pulp's scalar path.
#[test]
fn dispatched_model_passes_are_the_same_bits() {
    use fusekit::autodiff::seed;
    use fusekit::scalar::lift;
    use fusekit::{Continuous, Dual, Propagator};
    let wide = pulp::Arch::new();
    // Without AVX2 the dispatched path is the scalar one, and the comparison would be of a
    // path with itself: a pass there would claim what was not checked.
    #[cfg(target_arch = "x86_64")]
    assert!(
        std::arch::is_x86_feature_detected!("avx2"),
        "this CPU has no AVX2: there is no second path to compare with the scalar one"
    );
    let propagator = Continuous::new(Ins);
    for (x, u, _) in samples() {
        let dual = |arch: pulp::Arch| {
            arch.dispatch(
                #[inline(always)]
                || Ins.derivative::<Dual<NX>>(&seed(&x), &lift(&u), 0.0),
            )
        };
        let (a, b) = (dual(pulp::Arch::Scalar), dual(wide));
        for (p, q) in a.iter().zip(b.iter()) {
            assert_eq!(p.re.to_bits(), q.re.to_bits());
            for (e, f) in p.eps.iter().zip(&q.eps) {
                assert_eq!(e.to_bits(), f.to_bits());
            }
        }
        let step = |arch: pulp::Arch| {
            arch.dispatch(
                #[inline(always)]
                || propagator.propagate(&x, &u, 0.0, 0.01),
            )
        };
        let (a, b) = (step(pulp::Arch::Scalar), step(wide));
        assert!(a
            .iter()
            .zip(b.iter())
            .all(|(p, q)| p.to_bits() == q.to_bits()));
    }
}

/// An input the RK4 step cannot resolve (a rotation of radians per step, a specific force
/// beyond any IMU) is refused by every engine before it touches the filter: the EKF, the
/// error-state EKF and the UKF alike, the state, covariance and time left bit for bit.
#[test]
fn every_engine_refuses_an_input_outside_the_ins_domain() {
    use fusekit::{EngineKind, Filter, FilterError};
    use fusekit_models::ins::{MAX_ROTATION_PER_STEP, MAX_SPECIFIC_FORCE};
    use fusekit_models::rd08::Scenario;
    let x0 = state(
        -23.21f64.to_radians(),
        600.0,
        [0.0; 3],
        (0.0, 1.48, 0.0),
        0.0,
        0.0,
    );
    let dt = 0.01;
    let gyro = |w: f64| SVector::<f64, NU>::from_column_slice(&[w, 0.0, 0.0, 0.0, 0.0, -9.8]);
    let accel = |f: f64| SVector::<f64, NU>::from_column_slice(&[0.0, 0.0, 0.0, f, 0.0, 0.0]);
    for kind in EngineKind::ALL {
        let scenario = Scenario::default()
            .with_engine(kind)
            .with_particle(fusekit::engine::ParticleConfig::default().with_particles(64));
        let mut filter = scenario.build_filter_at(x0, 0.0).unwrap();
        // Just inside the domain: accepted.
        filter
            .predict(&gyro(0.99 * MAX_ROTATION_PER_STEP / dt), dt)
            .unwrap();
        filter
            .predict(&accel(0.99 * MAX_SPECIFIC_FORCE), dt)
            .unwrap();
        for u in [
            gyro(1.01 * MAX_ROTATION_PER_STEP / dt),
            gyro(1e30),
            accel(1.01 * MAX_SPECIFIC_FORCE),
        ] {
            let (x, p, t) = (filter.estimate(), filter.covariance(), filter.time());
            let err = filter.predict(&u, dt).unwrap_err();
            assert!(
                matches!(err, FilterError::InputOutOfDomain { .. }),
                "{kind}: {err}"
            );
            assert_eq!(filter.estimate(), x, "{kind}: state changed");
            assert_eq!(filter.covariance(), p, "{kind}: covariance changed");
            assert_eq!(filter.time(), t, "{kind}: time changed");
        }
    }
}
