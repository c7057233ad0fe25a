//! Flight-level tests of the truth simulation. The default flight is flown once and shared
//! (≈ 0.2 s with the test profile), always at the default 1 ms step: no coarser step needed.

use super::*;
use crate::earth::{dcm_ecef_to_ned, earth_rate_ned, normal_gravity, radii, transport_rate_ned};
use fusekit::manifold::{quat_mul, quat_to_dcm};
use nalgebra::{Vector3, Vector4};
use std::sync::OnceLock;

fn flight() -> &'static Trajectory {
    static F: OnceLock<Trajectory> = OnceLock::new();
    F.get_or_init(|| simulate_rd08().expect("default flight"))
}

fn rocket() -> Rocket {
    Rocket::rd08().unwrap()
}

#[test]
fn quat_ned_to_ecef_matches_the_dcm() {
    for (lat, lon) in [(-0.405, -0.8), (0.0, 0.0), (1.2, 2.5)] {
        let c = quat_to_dcm(&quat_ned_to_ecef(lat, lon));
        assert!((c - dcm_ecef_to_ned(lat, lon).transpose()).norm() < 1e-15);
    }
}

/// The paper reports apogee "≈ 3 km" at "≈ 26 s" and the vehicle file was tuned to that.
/// The tolerances (±10 % in height, ±3 s) allow for modelling choices the paper does not
/// fix (damping model, rail-exit handling, nose CP) but not for physics errors: a wrong
/// reference area (d² instead of πr², +27 % drag), a missing gravity term or a mass-flow
/// error each move the apogee by several hundred metres.
#[test]
fn apogee_and_its_time_match_the_paper() {
    let apo = flight().apogee().unwrap();
    assert!((apo.height_above_pad - 3000.0).abs() < 300.0, "{apo:?}");
    assert!((apo.t - 26.0).abs() < 3.0, "{apo:?}");
    // At apogee the vertical velocity vanishes.
    let s = flight().samples.iter().find(|s| s.t == apo.t).unwrap();
    assert!(s.v_ned[2].abs() < 0.1, "vD at apogee {}", s.v_ned[2]);
}

#[test]
fn no_roll_and_pitch_over_at_apogee() {
    let tr = flight();
    // No roll forcing (no cant, symmetric aero, I_y = I_z): p relative to NED stays at the
    // earth/transport-rate residue, ~1e-4 rad/s.
    assert!(
        tr.max_abs_roll_rate() < 1e-3,
        "max |p| {}",
        tr.max_abs_roll_rate()
    );
    // Weathercocking as the velocity turns over: the paper shows ≈ −0.47 rad/s.
    let qmax = tr.max_abs_pitch_rate();
    assert!((0.1..1.0).contains(&qmax), "max |q| {qmax}");
    let qmin = tr.min_pitch_rate().unwrap();
    let apo = tr.apogee().unwrap();
    assert!(qmin.omega_nb[1] < -0.1, "pitch-over is nose down");
    assert!(
        (qmin.t - apo.t).abs() < 5.0,
        "pitch-over at {} s, apogee {} s",
        qmin.t,
        apo.t
    );
    // The motion stays in the vertical plane of the rail: yaw rate ≪ pitch rate.
    assert!(
        tr.max_abs_rate(2) < 0.05 * qmax,
        "max |r| {}",
        tr.max_abs_rate(2)
    );
    // Quaternions stay unit.
    for s in &tr.samples {
        assert!((s.q_nb.norm() - 1.0).abs() < 1e-12);
    }
}

#[test]
fn mass_and_impulse_over_the_burn() {
    let tr = flight();
    let first = &tr.samples[0];
    assert!((first.mass - 24.365).abs() < 1e-12);
    let bo = tr.burnout().unwrap();
    assert!(bo.t > 4.9 && bo.t <= 4.91 + 1e-9, "burnout at {}", bo.t);
    assert!((bo.mass - 20.770).abs() < 1e-9, "{}", bo.mass);
    assert!(tr.samples.windows(2).all(|w| w[1].mass <= w[0].mass));
    assert!((tr.samples.last().unwrap().mass - 20.770).abs() < 1e-9);
    // Delivered impulse: trapezoid of the sampled thrust (100 Hz against a piecewise-linear
    // curve with knots off the grid: a few N s of quadrature error).
    let imp: f64 = tr
        .samples
        .windows(2)
        .map(|w| 0.5 * (w[0].thrust + w[1].thrust) * (w[1].t - w[0].t))
        .sum();
    assert!((imp - 6421.0).abs() < 15.0, "impulse {imp}");
    let exact = rocket().thrust_curve().total_impulse();
    assert!((exact - 6421.0).abs() < 5.0, "impulse {exact}");
    // Mid-burn the mass follows the delivered impulse.
    let s = tr.samples.iter().find(|s| s.t >= 2.0).unwrap();
    let burnt = 3.595 * rocket().thrust_curve().impulse(s.t) / exact;
    assert!((s.mass - (24.365 - burnt)).abs() < 1e-9);
}

#[test]
fn at_rest_on_the_rail_before_ignition() {
    let s = &flight().samples[0];
    assert_eq!(s.t, 0.0);
    assert_eq!(s.thrust, 0.0);
    assert!(s.on_rail);
    assert_eq!(s.v_ned, Vector3::zeros());
    let c_bn = quat_to_dcm(&s.q_nb).transpose();
    let g = normal_gravity(s.lat, s.h);
    // The accelerometer reads the rail reaction, −g; the gyro reads the earth rate.
    assert!(
        (s.f_b + c_bn * Vector3::new(0.0, 0.0, g)).norm() < 1e-12,
        "{:?}",
        s.f_b
    );
    assert!((s.f_b.norm() - g).abs() < 1e-12);
    assert!((s.omega_ib - c_bn * earth_rate_ned(s.lat)).norm() < 1e-17);
    assert!(s.omega_nb.norm() < 1e-17);
    // Attitude: 3-2-1 yaw 10°, pitch 85°, roll 0.
    let (r, p, y) = crate::earth::quat_to_euler(&s.q_nb);
    assert!(r.abs() < 1e-12 && (p - 85f64.to_radians()).abs() < 1e-12);
    assert!((y - 10f64.to_radians()).abs() < 1e-12);
}

#[test]
fn one_dof_along_the_rail() {
    let tr = flight();
    let s0 = &tr.samples[0];
    let axis = quat_to_dcm(&s0.q_nb) * Vector3::x();
    let on: Vec<_> = tr.samples.iter().filter(|s| s.on_rail).collect();
    assert!(on.len() > 10, "{} samples on the rail", on.len());
    for s in &on {
        // Velocity along the rail (NED turns by ~1e-6 rad over 5 m: tolerance 1e-5 |v|).
        assert!(s.v_ned.cross(&axis).norm() <= 1e-5 * s.v_ned.norm() + 1e-12);
        assert!(s.v_ned.dot(&axis) >= 0.0, "no sliding back");
        assert!(
            (s.q_nb - s0.q_nb).norm() < 1e-5,
            "attitude held by the rail"
        );
        // Fixed to the earth: ω_eb = 0, so relative to NED only the transport rate remains.
        let w_en = transport_rate_ned(s.lat, s.h, &s.v_ned);
        let c_bn = quat_to_dcm(&s.q_nb).transpose();
        assert!((s.omega_nb + c_bn * w_en).norm() < 1e-15);
    }
    // The rail is left at ≈ 5.18 m travelled, at a safe speed.
    let ex = tr.rail_exit().unwrap();
    let prev = on.last().unwrap();
    assert!(prev.t < ex.t);
    assert!(
        ex.v_ned.norm() > 20.0 && ex.v_ned.norm() < 50.0,
        "{}",
        ex.v_ned.norm()
    );
}

#[test]
fn a_weak_motor_never_leaves_the_pad() {
    // Peak thrust 150 N < axial weight ≈ 237 N: the rocket must sit still (no sliding back).
    let mut v = Vehicle::rd08().unwrap();
    v.motor.thrust_curve = vec![[0.0, 0.0], [1.0, 150.0], [4.901, 0.0]];
    let tr = Rocket::new(v)
        .unwrap()
        .simulate(&SimConfig {
            duration: 6.0,
            ..SimConfig::default()
        })
        .unwrap();
    assert_eq!(tr.samples.len(), 601);
    let s0 = tr.samples[0];
    for s in &tr.samples {
        assert!(s.on_rail);
        assert_eq!(s.v_ned, Vector3::zeros());
        assert_eq!((s.lat, s.lon, s.h), (s0.lat, s0.lon, s0.h));
        assert!((s.f_b.norm() - normal_gravity(s.lat, s.h)).abs() < 1e-12);
    }
}

/// Mechanical energy per unit mass in the earth frame, E = ½|v|² + ∫γ dh (+ rotational).
/// Coriolis does no work and normal gravity is along the ellipsoid normal (the gradient of
/// the geodetic height), so after burnout E can only fall (drag), and during the burn thrust
/// makes it rise.
#[test]
fn energy_rises_under_thrust_and_falls_after() {
    let tr = flight();
    let rk = rocket();
    let mut pot = 0.0;
    let mut energies = vec![];
    for (k, s) in tr.samples.iter().enumerate() {
        if k > 0 {
            let p = &tr.samples[k - 1];
            pot += 0.5 * (normal_gravity(p.lat, p.h) + normal_gravity(s.lat, s.h)) * (s.h - p.h);
        }
        let mp = rk.mass_properties(s.t);
        let w = s.omega_nb;
        let rot = 0.5
            * (mp.inertia_axial * w[0] * w[0] + mp.inertia_lateral * (w[1] * w[1] + w[2] * w[2]))
            / s.mass;
        energies.push((s.t, 0.5 * s.v_ned.norm_squared() + pot + rot));
    }
    let burn: Vec<_> = energies
        .iter()
        .filter(|e| e.0 > 0.02 && e.0 < 4.8)
        .collect();
    assert!(
        burn.windows(2).all(|w| w[1].1 > w[0].1),
        "thrust adds energy"
    );
    let coast: Vec<_> = energies.iter().filter(|e| e.0 > 5.0).collect();
    let worst = coast
        .windows(2)
        .map(|w| w[1].1 - w[0].1)
        .fold(f64::NEG_INFINITY, f64::max);
    assert!(worst < 1e-4, "energy rose by {worst} J/kg in a coast step");
    let (e0, e1) = (coast[0].1, coast[coast.len() - 1].1);
    assert!(e1 < e0 - 1000.0, "drag dissipates: {e0} -> {e1}");
}

/// The truth obeys the INS mechanization: the central differences of the sampled v_NED, q_nb
/// and (φ, λ, h) match v̇ = C_nb f + g − (2ω_ie + ω_en) × v, q̇ = ½ q ⊗ ω_nb and eq. 7,
/// evaluated with the sample's own (instantaneous) f_b and ω_ib, to O(Δt²).
#[test]
fn truth_satisfies_the_ins_mechanization() {
    let tr = flight();
    let mut worst = [0.0f64; 3];
    for w in tr.samples.windows(3) {
        let (a, s, b) = (&w[0], &w[1], &w[2]);
        if s.t < 5.5 || s.t > 20.0 {
            continue; // smooth coast: the difference quotient's error is well below the bounds
        }
        let dt = b.t - a.t;
        let c_nb = quat_to_dcm(&s.q_nb);
        let w_ie = earth_rate_ned(s.lat);
        let w_en = transport_rate_ned(s.lat, s.h, &s.v_ned);
        let vdot = c_nb * s.f_b + Vector3::new(0.0, 0.0, normal_gravity(s.lat, s.h))
            - (2.0 * w_ie + w_en).cross(&s.v_ned);
        worst[0] = worst[0].max(((b.v_ned - a.v_ned) / dt - vdot).norm());
        let w_nb = s.omega_ib - c_nb.transpose() * (w_ie + w_en);
        assert!((w_nb - s.omega_nb).norm() < 1e-15);
        let qdot = quat_mul(&s.q_nb, &Vector4::new(0.0, w_nb[0], w_nb[1], w_nb[2])) * 0.5;
        worst[1] = worst[1].max(((b.q_nb - a.q_nb) / dt - qdot).norm());
        let (rn, rm) = radii(s.lat);
        let pdot = Vector3::new(
            s.v_ned[0] / (rm + s.h),
            s.v_ned[1] / ((rn + s.h) * s.lat.cos()),
            -s.v_ned[2],
        );
        let dp = Vector3::new(b.lat - a.lat, b.lon - a.lon, b.h - a.h) / dt;
        let e = dp - pdot;
        worst[2] = worst[2].max((e[0] * rm).hypot(e[1] * rn).hypot(e[2]));
    }
    assert!(
        worst[0] < 2e-4,
        "velocity derivative mismatch {} m/s²",
        worst[0]
    );
    assert!(
        worst[1] < 1e-5,
        "quaternion derivative mismatch {} 1/s",
        worst[1]
    );
    assert!(
        worst[2] < 1e-4,
        "position derivative mismatch {} m/s",
        worst[2]
    );
}

#[test]
fn output_is_instantaneous_and_step_converged() {
    let rk = rocket();
    let base = SimConfig {
        duration: 30.0,
        ..SimConfig::default()
    };
    let a = rk.simulate(&base).unwrap();
    // 50 Hz output with the same 1 ms step: the same states at the common instants.
    let b = rk
        .simulate(&SimConfig {
            output_rate_hz: 50.0,
            ..base
        })
        .unwrap();
    assert_eq!(b.samples.len(), 1501);
    for (k, s) in b.samples.iter().enumerate() {
        let r = &a.samples[2 * k];
        assert!((s.t - r.t).abs() < 1e-12);
        assert!((s.h - r.h).abs() < 1e-6 && (s.f_b - r.f_b).norm() < 1e-6);
        assert!((s.omega_ib - r.omega_ib).norm() < 1e-9);
    }
    // Halving the step changes the flight negligibly (RK4 at 1 ms is converged).
    let c = rk
        .simulate(&SimConfig {
            max_step: 0.5e-3,
            ..base
        })
        .unwrap();
    let (pa, pc) = (a.apogee().unwrap(), c.apogee().unwrap());
    assert!(
        (pa.height_above_pad - pc.height_above_pad).abs() < 0.05,
        "{pa:?} {pc:?}"
    );
    let worst_q = a
        .samples
        .iter()
        .zip(&c.samples)
        .map(|(x, y)| (x.omega_nb - y.omega_nb).norm())
        .fold(0.0, f64::max);
    assert!(worst_q < 1e-3, "rate difference {worst_q}");
}

#[test]
fn config_errors_and_ground_stop() {
    let rk = rocket();
    for bad in [
        SimConfig {
            max_step: 0.0,
            ..SimConfig::default()
        },
        SimConfig {
            output_rate_hz: f64::NAN,
            ..SimConfig::default()
        },
        SimConfig {
            duration: -1.0,
            ..SimConfig::default()
        },
    ] {
        assert!(matches!(rk.simulate(&bad), Err(SimError::Config { .. })));
    }
    // The default 52 s ends at ground impact if that comes first; no sample below the pad.
    let tr = flight();
    let pad = tr.pad_height().unwrap();
    assert!(tr.samples.iter().all(|s| s.h >= pad - 1e-9));
    assert!(tr.duration() <= 52.0 + 1e-9);
}
