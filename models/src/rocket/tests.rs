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

/// The paper reports apogee "around 3 km after 26 s of flight" and the vehicle file was
/// tuned to it. Those figures are rounded (3 km to one significant figure, 26 s to the
/// second) and the paper's vehicle data are unpublished, so this checks the tuning: the time
/// to the paper's precision, the height to ±10 %. It cannot see a physics error of a few per
/// cent — a reference area of d² instead of πr² (+27 % drag) lowers the apogee by 118 m —
/// which [`six_dof_matches_the_pitch_plane_model`] does.
#[test]
fn apogee_and_its_time_match_the_paper() {
    let apo = flight().apogee().unwrap();
    assert!((apo.height_above_pad - 3000.0).abs() < 300.0, "{apo:?}");
    assert!((apo.t - 26.0).abs() < 0.5, "{apo:?}");
    // At apogee the vertical velocity vanishes.
    let s = flight().samples.iter().find(|s| s.t == apo.t).unwrap();
    assert!(s.v_ned[2].abs() < 0.1, "vD at apogee {}", s.v_ned[2]);
}

/// The flight in the vertical plane of the rail, integrated apart from the 6-DOF's ECEF
/// equations, quaternions and geodetic conversions: a rigid body in a flat, non-rotating
/// frame (x along the rail's azimuth, z up) under height-dependent normal gravity, with the
/// same thrust, mass properties, atmosphere and normal force, pitch damping and jet damping
/// ([`AeroModel::loads`]), but its own axial drag ½ρV²·C_D(M)·πr² from the airframe radius
/// and its own rail. Returns (t, height above the pad, pitch rate q) every 10 ms to `t_end`.
fn pitch_plane(rk: &Rocket, t_end: f64) -> Vec<(f64, f64, f64)> {
    type State = nalgebra::SVector<f64, 6>; // x, z, ẋ, ż, pitch θ, q
    let v = rk.vehicle();
    let (lat, pad) = (v.site.latitude_deg.to_radians(), v.site.height_m);
    let elevation = v.site.rail_elevation_deg.to_radians();
    let area = std::f64::consts::PI * v.airframe.radius_m.powi(2);
    let derivative = |t: f64, s: &State, on_rail: bool| {
        let mp = rk.mass_properties(t);
        let (theta, q) = (s[4], s[5]);
        // Body x (nose) and z (belly) in the plane.
        let x_b = Vector3::new(theta.cos(), theta.sin(), 0.0);
        let z_b = Vector3::new(theta.sin(), -theta.cos(), 0.0);
        let vel = Vector3::new(s[2], s[3], 0.0);
        let air = crate::atmosphere::isa(pad + s[1]).unwrap();
        let v_b = Vector3::new(vel.dot(&x_b), 0.0, vel.dot(&z_b));
        let rate = Vector3::new(0.0, if on_rail { 0.0 } else { q }, 0.0);
        let loads = rk
            .aero()
            .loads(&v_b, &rate, air.density, air.speed_of_sound, mp.cg);
        let speed = vel.norm();
        let drag = 0.5 * air.density * area * rk.aero().cd(speed / air.speed_of_sound) * speed;
        let axial = rk.thrust_curve().thrust(t) - drag * v_b[0];
        let gravity = Vector3::new(0.0, -normal_gravity(lat, pad + s[1]), 0.0);
        let mut a = (x_b * axial + z_b * loads.force[2]) / mp.mass + gravity;
        let mut d = State::zeros();
        if on_rail {
            let along = x_b.dot(&a);
            a = x_b
                * if vel.dot(&x_b) <= 0.0 {
                    along.max(0.0)
                } else {
                    along
                };
        } else {
            let jet = -mp.mass_rate.abs() * (mp.cg - v.motor.nozzle_at_m).powi(2) * q;
            d[4] = q;
            d[5] = (loads.moment[1] + jet - mp.inertia_lateral_rate * q) / mp.inertia_lateral;
        }
        d[0] = s[2];
        d[1] = s[3];
        d[2] = a[0];
        d[3] = a[1];
        d
    };
    let dt = 1e-3;
    let mut s = State::zeros();
    s[4] = elevation;
    let mut on_rail = true;
    let mut out = vec![(0.0, 0.0, 0.0)];
    for k in 1..=(t_end / dt).round() as usize {
        let t = (k - 1) as f64 * dt;
        let k1 = derivative(t, &s, on_rail);
        let k2 = derivative(t + dt / 2.0, &(s + k1 * (dt / 2.0)), on_rail);
        let k3 = derivative(t + dt / 2.0, &(s + k2 * (dt / 2.0)), on_rail);
        let k4 = derivative(t + dt, &(s + k3 * dt), on_rail);
        s += (k1 + (k2 + k3) * 2.0 + k4) * (dt / 6.0);
        if on_rail && s[0] * elevation.cos() + s[1] * elevation.sin() >= v.site.rail_length_m {
            on_rail = false;
        }
        if k % 10 == 0 {
            out.push((k as f64 * dt, s[1], s[5]));
        }
    }
    out
}

/// The 6-DOF against [`pitch_plane`]: what the plane leaves out is the Earth's rotation and
/// curvature. Coriolis deflects the rising rocket by at most Δv = 2Ω ∫|v| dt ≈ 0.45 m/s up
/// to apogee (mostly westward, across the plane), which bounds the apogee's difference by
/// 2Ω ∫|v|(t_apo − t) dt ≈ 8 m (as if it all acted upward), its time by Δv/g plus one
/// output interval, and the peak pitch rate — the velocity's turn rate g/V at apogee,
/// amplified by the weathercock response — by 1.2·Δv/V ≈ 2.4 % (the peak goes as V^−1.1
/// here: 27 % more drag in the plane model gives −3.9 % in V and +4.4 % in q). Curvature
/// adds x²/2R ≈ 3 cm. A d² reference area (+27 % drag) moves the apogee by −118 m and the
/// peak rate by +4.4 %; 3 % more drag moves the apogee by −14 m.
#[test]
fn six_dof_matches_the_pitch_plane_model() {
    const EARTH_RATE: f64 = 7.292115e-5;
    let tr = flight();
    let apo = tr.apogee().unwrap();
    let plane = pitch_plane(&rocket(), 35.0);
    let (mut dv, mut dh) = (0.0, 0.0);
    for w in tr.samples.windows(2).take_while(|w| w[1].t <= apo.t) {
        let (speed, dt) = (
            0.5 * (w[0].v_ned.norm() + w[1].v_ned.norm()),
            w[1].t - w[0].t,
        );
        dv += 2.0 * EARTH_RATE * speed * dt;
        dh += 2.0 * EARTH_RATE * speed * (apo.t - 0.5 * (w[0].t + w[1].t)) * dt;
    }
    let plane_apo = plane
        .iter()
        .fold(plane[0], |m, p| if p.1 > m.1 { *p } else { m });
    let s = tr.samples.iter().find(|s| s.t == apo.t).unwrap();
    let dt = dv / normal_gravity(s.lat, s.h) + 0.01;
    let plane_q = plane.iter().map(|p| p.2.abs()).fold(0.0, f64::max);
    let (q, v_apo) = (tr.max_abs_pitch_rate(), s.v_ned.norm());
    println!(
        "6-DOF: apogee {:.2} m at {:.2} s, max |q| {q:.4} rad/s; pitch plane: {:.2} m at {:.2} s, {plane_q:.4} rad/s; bounds ±{dh:.2} m, ±{dt:.3} s, ±{:.1} %",
        apo.height_above_pad,
        apo.t,
        plane_apo.1,
        plane_apo.0,
        120.0 * dv / v_apo
    );
    assert!((apo.height_above_pad - plane_apo.1).abs() < dh);
    assert!((apo.t - plane_apo.0).abs() < dt);
    assert!((q / plane_q - 1.0).abs() < 1.2 * dv / v_apo);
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
    // Weathercocking as the velocity turns over: the paper shows ≈ −0.47 rad/s for its
    // (unpublished) vehicle; this one's peak is pinned by the pitch-plane model above.
    let qmax = tr.max_abs_pitch_rate();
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
