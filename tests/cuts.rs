//! Rotations and angles at their cuts: a quaternion and its negative are one rotation (a
//! truth file with `q₀ < 0` scores as its positive twin, a UKF whose sigma points straddle
//! the sign estimates as from the twin), and angles wrap at exactly ±π (the models'
//! `wrap_pi`, the GPS longitude at the antimeridian, a UKF's mean of bearings across the
//! cut).

use std::f64::consts::{PI, TAU};

use crate::common::spin::Spin;
use crate::common::Scratch;

use fusekit::manifold::{quat_exp, quat_mul, quat_to_dcm, rotate_transposed};
use fusekit::{
    Discrete, DiscreteProcessModel, Euclidean, Filter, MeasurementModel, ProcessNoise,
    QuaternionBlock, Scalar, StateSpace, Ukf,
};
use fusekit_models::ins::{position_error_ned, wrap_pi, Gps, InsSpace, NE, NX, QUAT};
use fusekit_models::io::{read_truth, ReadOptions};
use fusekit_models::rd08::metrics::{run_metrics, state_error};
use fusekit_models::rd08::{truth_states, Estimate, FilterRun};
use nalgebra::{Matrix2, SMatrix, SVector, Vector2, Vector3, Vector4};

fn bits<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> Vec<u64> {
    m.iter().map(|v| v.to_bits()).collect()
}

// ------------------------------------------------------------------ quaternion sign

/// A truth file whose quaternions are written with `q₀ < 0` is read as written (the
/// reader does not flip the sign), and the RD-08 metrics score an estimate against it
/// exactly as against the same file with `+q`: the attitude error, the NEES and every
/// other error are the same values (the attitude error is a logarithm, which reads
/// either sign as the same rotation).
#[test]
fn a_truth_file_with_negative_q0_scores_as_its_positive_twin() {
    let dir = Scratch::new("cuts-truth");
    // Tumbling about a tilted axis, 2.5 rad from the NED axes: q₀ = cos(1.27) ≈ 0.3.
    let attitude = |t: f64| quat_exp(&Vector3::new(0.3, -0.2, 2.5 + 0.1 * t));
    let write = |name: &str, sign: f64| {
        let mut text = String::from("t,lat_deg,lon_deg,h_m,vn,ve,vd,q0,q1,q2,q3,p,q,r,fx,fy,fz\n");
        for k in 0..11 {
            let t = 0.1 * k as f64;
            let q = attitude(t) * sign;
            text += &format!(
                "{t:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},0,0,0.1,1.5,-0.25,-9.8\n",
                67.89 + 1e-5 * t,
                21.1,
                250.0 + 30.0 * t,
                3.0,
                -1.0,
                -30.0,
                q[0],
                q[1],
                q[2],
                q[3],
            );
        }
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        read_truth(&path, ReadOptions::TRUTH).unwrap()
    };
    let (plus, minus) = (write("plus.csv", 1.0), write("minus.csv", -1.0));
    for (a, b) in plus.iter().zip(&minus) {
        assert!(
            a.q_nb[0] > 0.25 && b.q_nb[0] < -0.25,
            "{} {}",
            a.q_nb,
            b.q_nb
        );
        assert_eq!(bits(&b.q_nb), bits(&-a.q_nb), "read as written");
        // The reconstructed gyro reading goes through the rotation matrix: the same bits.
        assert_eq!(bits(&b.omega_ib), bits(&a.omega_ib));
    }
    let (bg, ba) = (
        Vector3::new(1e-3, -2e-3, 5e-4),
        Vector3::new(0.02, 0.0, -0.01),
    );
    let (truth_plus, truth_minus) = (
        truth_states(&plus, &bg, &ba),
        truth_states(&minus, &bg, &ba),
    );
    // Estimates 10° off in yaw (body axes), a metre off in height, with a covariance
    // that couples attitude and position.
    let mut offset = SVector::<f64, NE>::zeros();
    offset[5] = 1.0;
    offset[QUAT + 2] = 10f64.to_radians();
    let b = SMatrix::<f64, NE, NE>::from_fn(|r, c| ((r * 7 + c * 3) % 11) as f64 / 110.0);
    let p = b * b.transpose() + SMatrix::<f64, NE, NE>::identity() * 0.01;
    let estimates = |truth: &[SVector<f64, NX>]| FilterRun {
        estimates: plus
            .iter()
            .zip(truth)
            .map(|(s, x)| Estimate {
                t: s.t,
                x: InsSpace::default().plus(x, &offset),
                p,
            })
            .collect(),
        ..FilterRun::default()
    };
    let sizes = [1e-3, 2e-3, 5e-4, 0.02, 0.0, 0.01];
    let reference = run_metrics(&estimates(&truth_plus), &truth_plus, sizes);
    // The yaw error is the 10° put in (the error is read in the same body axes).
    assert!(
        (reference.attitude_deg.last - Vector3::new(0.0, 0.0, 10.0)).amax() < 1e-12,
        "{}",
        reference.attitude_deg.last
    );
    // Each estimate scored against the other sign's truth, and the twin estimates too.
    for (run, truth) in [
        (estimates(&truth_plus), &truth_minus),
        (estimates(&truth_minus), &truth_plus),
        (estimates(&truth_minus), &truth_minus),
    ] {
        // Equal values (`==`): an error component that is exactly zero may come out as
        // −0 from one sign and +0 from the other.
        let m = run_metrics(&run, truth, sizes);
        assert_eq!(m.attitude_deg, reference.attitude_deg);
        assert_eq!(m.mean_nees, reference.mean_nees);
        assert_eq!(m.block_nees, reference.block_nees);
        assert_eq!(m.nees, reference.nees);
        for ((e, x), (e0, x0)) in run
            .estimates
            .iter()
            .zip(truth)
            .zip(estimates(&truth_plus).estimates.iter().zip(&truth_plus))
        {
            assert_eq!(state_error(e, x), state_error(e0, x0));
        }
    }
}

/// A known navigation-frame vector read in body axes (an accelerometer reading gravity,
/// a magnetometer the field): quadratic in the quaternion, so blind to its sign.
struct BodyVector {
    reference: Vector3<f64>,
}

impl MeasurementModel<7, 3> for BodyVector {
    fn measure<S: Scalar>(&self, x: &SVector<S, 7>) -> SVector<S, 3> {
        let c = quat_to_dcm(&Vector4::new(x[0], x[1], x[2], x[3]));
        rotate_transposed(&c, &self.reference.map(S::from_f64))
    }
    fn noise(&self) -> nalgebra::Matrix3<f64> {
        nalgebra::Matrix3::identity() * 1e-4
    }
}

type SpinSpace = QuaternionBlock<0, 7, 6>;

/// A state with attitude `q`, spinning at a fixed rate.
fn spin_state(q: Vector4<f64>) -> SVector<f64, 7> {
    SVector::<f64, 7>::from_column_slice(&[q[0], q[1], q[2], q[3], 0.02, -0.01, 0.3])
}

/// Flies a UKF from `x0` through 10 predicts and vector updates, the reference vector
/// `reference`; returns its estimate and covariance after every update.
fn fly_spin(
    x0: SVector<f64, 7>,
    reference: Vector3<f64>,
) -> Vec<(SVector<f64, 7>, SMatrix<f64, 6, 6>)> {
    let sd = [0.1, 0.1, 0.1, 0.01, 0.01, 0.01];
    let p0 = SMatrix::<f64, 6, 6>::from_diagonal(&SVector::from_fn(|i, _| sd[i] * sd[i]));
    let noise = ProcessNoise::<0, 6>::additive(SMatrix::<f64, 6, 6>::identity() * 1e-6);
    let mut ukf = Ukf::new(Discrete(Spin), SpinSpace::default(), x0, p0, noise, 0.0).unwrap();
    let sensor = BodyVector { reference };
    (0..10)
        .map(|k| {
            ukf.predict(&SVector::zeros(), 0.1).unwrap();
            // Readings a few hundredths off the prediction, the same for every run.
            let z = sensor.measure(&ukf.estimate())
                + Vector3::new(0.03, -0.02, 0.01) * ((k % 3) as f64 - 1.0);
            ukf.update(&sensor, &z).unwrap();
            (ukf.estimate(), ukf.covariance())
        })
        .collect()
}

/// A UKF whose attitude is 0.05 rad short of a half-turn (q₀ ≈ 0.025) with 0.1 rad of
/// attitude σ: its sigma points at ±√6 σ straddle q₀ = 0. Started from `x` and from its
/// sign-flipped twin, it gives the same estimates to the bit (the twin's quaternion
/// negated) and the same covariances; and it gives the estimates of the same problem
/// rotated to near the identity (where nothing straddles), to the mean's settling
/// tolerance.
#[test]
fn ukf_sigma_points_straddling_the_quaternion_sign_estimate_as_the_twin() {
    let space = SpinSpace::default();
    let q = quat_exp(&Vector3::new(0.0, 0.0, PI - 0.05));
    let x = spin_state(q);
    assert!(q[0] > 0.0 && q[0] < 0.03, "{q}");
    // The sigma point along +z of the attitude (Merwe α = 1, κ = 0: √6 σ) has q₀ < 0.
    let mut along_z = SVector::<f64, 6>::zeros();
    along_z[2] = 6f64.sqrt() * 0.1;
    assert!(space.plus(&x, &along_z)[0] < 0.0);
    let mut twin = x;
    for k in 0..4 {
        twin[k] = -twin[k];
    }
    let reference = Vector3::new(0.3, -0.4, 1.0);
    let (runs, twins) = (fly_spin(x, reference), fly_spin(twin, reference));
    for (k, ((x, p), (xt, pt))) in runs.iter().zip(&twins).enumerate() {
        let mut negated = *x;
        for i in 0..4 {
            negated[i] = -negated[i];
        }
        assert_eq!(bits(xt), bits(&negated), "update {k}");
        assert_eq!(bits(pt), bits(p), "update {k}");
    }

    // The same problem left-multiplied by r: the attitude near the identity, the
    // reference vector turned with it (so the readings are the same), the body-frame
    // covariance unchanged.
    let r = quat_exp(&Vector3::new(0.0, 0.0, -(PI - 0.05)));
    let rotated = fly_spin(spin_state(quat_mul(&r, &q)), quat_to_dcm(&r) * reference);
    for (k, ((x, p), (xr, pr))) in runs.iter().zip(&rotated).enumerate() {
        let mut turned = *x;
        let qx = quat_mul(&r, &Vector4::new(x[0], x[1], x[2], x[3]));
        turned.fixed_rows_mut::<4>(0).copy_from(&qx);
        let gap = space.minus(xr, &turned);
        // Each run's means stop within 1e-12 of the points' spread (≈ 0.25 rad, 0.025
        // rad/s) of the Karcher condition, and they may stop a pass apart: 20 means (a
        // predict and an update each step) put the two runs up to 20 · 1e-12 · 0.25 =
        // 5e-12 apart, far above the round-off of the arithmetic itself.
        assert!(gap.amax() < 5e-12, "update {k}: {gap}");
        // A covariance is a weighted sum of products of deviations (≤ 0.25): a mean
        // moved by δ moves it by at most 2 · 0.25 · δ.
        assert!(
            (p - pr).amax() < 2.0 * 0.25 * 5e-12,
            "update {k}: {}",
            (p - pr).amax()
        );
    }
}

// ------------------------------------------------------------------ angles at ±π

/// `wrap_pi` maps onto (−π, π] exactly: both ±π go to π (the bits of `PI`), and angles
/// a few ulps either side of every cut stay inside the interval and equal to themselves
/// modulo 2π.
#[test]
fn angles_wrap_onto_minus_pi_to_pi_at_exactly_the_cut() {
    assert_eq!(wrap_pi(PI).to_bits(), PI.to_bits());
    assert_eq!(wrap_pi(-PI).to_bits(), PI.to_bits());
    assert_eq!(wrap_pi(0.0).to_bits(), 0.0f64.to_bits());
    for n in -3..=3 {
        for side in [-1.0, 1.0] {
            let mut a = n as f64 * TAU + side * PI;
            for _ in 0..4 {
                a = a.next_down();
            }
            for _ in 0..9 {
                let w = wrap_pi(a);
                assert!(w > -PI && w <= PI, "{a} → {w}");
                // `a + π` rounds once (half an ulp of it), the rest is exact: `w` is `a`
                // modulo 2π to that.
                let turns = ((w - a) / TAU).round();
                let slack = 0.5 * f64::EPSILON * (a.abs() + PI) * 2.0;
                assert!(
                    (w - a - turns * TAU).abs() <= slack + f64::EPSILON * turns.abs() * TAU,
                    "{a} → {w}"
                );
                a = a.next_up();
            }
        }
    }
}

/// The GPS longitude residual across the antimeridian: 180° E against 180° W is no
/// innovation, 1e-7 rad either side of the cut is 2e-7 rad the short way; the position
/// error across the cut is the short way too.
#[test]
fn the_gps_longitude_residual_wraps_at_the_antimeridian() {
    let gps = Gps::from_degrees(1e-4, 1e-4, 20.0);
    let fix = |lon: f64| SVector::<f64, 3>::new(0.5, lon, 100.0);
    // −π − π is −2π exactly, which wraps to 0 exactly; π − (−π) = 2π, whose `+ π` rounds
    // once at 3π (half an ulp: 8.9e-16).
    assert_eq!(gps.residual(&fix(-PI), &fix(PI))[1], 0.0);
    let half_ulp_3pi = 0.5 * f64::EPSILON * 8.0;
    assert!(gps.residual(&fix(PI), &fix(-PI))[1].abs() <= half_ulp_3pi);
    let (east, west) = (PI - 1e-7, -PI + 1e-7);
    // Five roundings (the two longitudes, their difference, the wrap's two sums), each
    // at most half an ulp of 2π.
    let angle = 5.0 * 0.5 * f64::EPSILON * 4.0;
    let r = gps.residual(&fix(west), &fix(east))[1];
    assert!((r - 2e-7).abs() <= angle, "{r}");
    let r = gps.residual(&fix(east), &fix(west))[1];
    assert!((r + 2e-7).abs() <= angle, "{r}");
    let error = position_error_ned(
        &Vector3::new(0.5, west, 100.0),
        &Vector3::new(0.5, east, 100.0),
    );
    let (rn, _) = fusekit_models::earth::radii(0.5);
    let want = 2e-7 * (rn + 100.0) * 0.5f64.cos();
    assert!(
        (error[1] - want).abs() <= angle * (rn + 100.0),
        "{} vs {want}",
        error[1]
    );
}

/// Holds the state still (an update-only filter).
struct Still;

impl DiscreteProcessModel<2, 0> for Still {
    fn step<S: Scalar>(
        &self,
        x: &SVector<S, 2>,
        _u: &SVector<S, 0>,
        _t: f64,
        _dt: f64,
    ) -> SVector<S, 2> {
        *x
    }
}

/// The bearing (rad, in (−π, π]) of a position from the origin, its residual wrapped.
struct Bearing;

impl MeasurementModel<2, 1> for Bearing {
    fn measure<S: Scalar>(&self, x: &SVector<S, 2>) -> SVector<S, 1> {
        SVector::<S, 1>::new(x[1].atan2(x[0]))
    }
    fn noise(&self) -> SMatrix<f64, 1, 1> {
        SMatrix::<f64, 1, 1>::new(1e-4)
    }
    fn residual(&self, z: &SVector<f64, 1>, predicted: &SVector<f64, 1>) -> SVector<f64, 1> {
        SVector::<f64, 1>::new(wrap_pi(z[0] - predicted[0]))
    }
}

/// One bearing update of a UKF at `x0` with the prior `p0`.
fn bearing_update(
    x0: Vector2<f64>,
    p0: Matrix2<f64>,
    z: f64,
) -> (fusekit::Innovation<1>, Vector2<f64>, Matrix2<f64>) {
    let mut ukf = Ukf::new(
        Discrete(Still),
        Euclidean,
        x0,
        p0,
        ProcessNoise::additive(Matrix2::zeros()),
        0.0,
    )
    .unwrap();
    let innovation = ukf.update(&Bearing, &SVector::<f64, 1>::new(z)).unwrap();
    (innovation, ukf.estimate(), ukf.covariance())
}

/// A UKF's predicted bearing when its sigma points' bearings straddle the ±π cut: a
/// target 100 m out at bearing π − 0.03 with a 10 m cross-range σ puts one point at
/// π − 0.17 and one at −π + 0.11. Their mean is near π (a bearing read at the prior's
/// own bearing is a small innovation), not near 0, where the arithmetic mean of the
/// raw bearings lies; and the update is the same problem's turned by π (where nothing
/// straddles), to the round-off of the bearings.
#[test]
fn ukf_mean_of_bearings_across_the_cut_is_near_pi() {
    let x0 = Vector2::new(-100.0, 3.0);
    let p0 = Matrix2::new(1.0, 0.0, 0.0, 100.0);
    let at_prior = Bearing.measure(&x0)[0];
    assert!((at_prior - (PI - 0.03)).abs() < 1e-4, "{at_prior}");
    // The two cross-range points (√2 σ, Merwe α = 1, κ = 0) lie either side of the cut.
    let spread = 2f64.sqrt() * 10.0;
    let (above, below) = (
        Bearing.measure(&Vector2::new(-100.0, 3.0 + spread))[0],
        Bearing.measure(&Vector2::new(-100.0, 3.0 - spread))[0],
    );
    assert!(above > 2.9 && below < -2.9, "{above} {below}");
    // The raw mean of the four points' bearings (the centre's weight is 0) is ≈ 1.54
    // rad, half a turn from the cut: what a mean without the wrap would predict.
    let raw = (2.0 * at_prior + above + below) / 4.0;
    assert!((raw - PI).abs() > 1.5, "{raw}");

    let (innovation, x, p) = bearing_update(x0, p0, at_prior);
    // The points' bearings spread ±0.14 about π − 0.03; their mean lies within a few
    // mrad of the prior's bearing (atan2's curvature over the spread), not π/2 away.
    assert!(
        innovation.residual[0].abs() < 0.01,
        "{}",
        innovation.residual
    );
    let s = innovation.covariance[(0, 0)];
    assert!(s > 1e-4 && s < 0.03, "S = {s}: the spread squared, not π²");

    // The same geometry turned by π: the target at bearing −0.03, the reading with it.
    let z_turned = wrap_pi(at_prior - PI);
    let (turned, xt, pt) = bearing_update(-x0, p0, z_turned);
    // The two runs' bearings differ by the rounding of atan2 and of the wrap at π (a
    // few ulps of π each: 4e-15 allows 9). That moves S by 2 |Δz| δ ≤ 4 √S δ, the
    // positions by the gain (≈ 100 m/rad) times δ, and the covariance by K² δS
    // (≈ 1e4 δ).
    let angle = 4e-15;
    assert!(
        (innovation.residual[0] - turned.residual[0]).abs() <= angle,
        "{} vs {}",
        innovation.residual,
        turned.residual
    );
    assert!((s - turned.covariance[(0, 0)]).abs() <= angle * s.sqrt() * 4.0);
    assert!((x + xt).amax() <= angle * 100.0 * 4.0, "{x} vs {xt}");
    assert!((p - pt).amax() <= angle * 1e4, "{p} vs {pt}");
}
