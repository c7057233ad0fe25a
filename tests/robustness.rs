//! Robustness: malformed logs, GPS outliers and outages, a long run, fuzzing of the log
//! parser and of the filter steps, and checkpoint / resume.
//!
//! The measured figures are printed (`cargo test --test integration robustness -- --nocapture`).

use std::time::Instant;

use crate::common::rd08::{default_case, estimate_bits, fixes_in};
use crate::common::{seeded, Scratch};

use fusekit::manifold::{quat_normalize, quat_to_dcm};
use fusekit::run::Recording;
use fusekit::{Filter, KalmanConfig};
use fusekit_models::earth::{earth_rate_ned, euler_to_quat, normal_gravity, radii};
use fusekit_models::ins::{NE, NX};
use fusekit_models::io::{self, parse_gps, parse_imu, parse_truth, IoError, ReadOptions};
use fusekit_models::rd08::{run_flight, truth_states, FilterRun, InsEngine, Rd08Case, Scenario};
use fusekit_models::rocket::TruthSample;
use fusekit_models::sensors::{simulate_sensors, GpsFix, ImuSample, SensorConfig, SensorLog};
use nalgebra::{Matrix3, SMatrix, Vector3, Vector4};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// The default scenario with the χ² gate at 0.9999.
fn gated() -> Scenario {
    Scenario::default().with_filter(KalmanConfig::default().with_gate_probability(Some(0.9999)))
}

// ---------------------------------------------------------------- malformed files

const IMU_HEADER: &str = "t,gx,gy,gz,ax,ay,az\n";

fn imu_err(body: &str) -> IoError {
    parse_imu(
        "imu.csv",
        format!("{IMU_HEADER}{body}").as_bytes(),
        ReadOptions::IMU,
    )
    .expect_err("malformed log accepted")
}

#[test]
fn malformed_logs_are_errors_naming_file_line_and_column() {
    let ok = "0.00,0,0,0,0,0,-9.8\n";
    let cases: Vec<(IoError, &str)> = vec![
        (
            parse_imu("imu.csv", b"t,gx,gy,gz,ax,ay\n0,0,0,0,0,0\n", ReadOptions::IMU)
                .unwrap_err(),
            "imu.csv:1: missing column `az`",
        ),
        (
            parse_imu("imu.csv", b"t,gx,gy,gz,ax,ay,az,GX\n", ReadOptions::IMU).unwrap_err(),
            "imu.csv:1:8: column `gx` appears twice",
        ),
        (
            // The header's own line, after leading comments and blank lines.
            parse_imu(
                "imu.csv",
                b"# exported by a logger\n\n  # columns:\nt,gx,gy,gz,ax,ay\n",
                ReadOptions::IMU,
            )
            .unwrap_err(),
            "imu.csv:4: missing column `az`",
        ),
        (
            imu_err(&format!("{ok}  # a note\n\n0.01,0,0,0,0,0,zero\n")),
            "imu.csv:5:7: `az` = \"zero\" is not a number",
        ),
        (
            imu_err(&format!("{ok}0.01,0,zero,0,0,0,-9.8\n")),
            "imu.csv:3:3: `gy` = \"zero\" is not a number",
        ),
        (
            imu_err(&format!("{ok}0.01,0,0,,0,0,-9.8\n")),
            "imu.csv:3:4: `gz` = \"\" is not a number",
        ),
        (
            imu_err(&format!("{ok}0.01,0,0,0,NaN,0,-9.8\n")),
            "imu.csv:3:5: `ax` = NaN is not finite",
        ),
        (
            imu_err(&format!("{ok}0.01,0,0,0,0,-inf,-9.8\n")),
            "imu.csv:3:6: `ay` = -inf is not finite",
        ),
        (
            imu_err(&format!("{ok}0.01,0,0,0,0,0,1e400\n")),
            "imu.csv:3:7: `az` = inf is not finite",
        ),
        (
            imu_err(&format!("{ok}0.02,0,0,0,0,0,-9.8\n0.01,0,0,0,0,0,-9.8\n")),
            "imu.csv:4:1: time t = 0.01 s does not increase (previous row: 0.02 s)",
        ),
        (
            imu_err(&format!("{ok}0.01,0,0,0,0,0,-9.8\n0.01,0,0,0,0,0,-9.8\n")),
            "imu.csv:4:1: time t = 0.01 s does not increase",
        ),
        (
            imu_err(&format!("{ok}0.5,0,0,0,0,0,-9.8\n2,0,0,0,0,0,-9.8\n")),
            "imu.csv:4:1: gap of 1.5 s before t = 2 s exceeds the maximum 0.5 s",
        ),
        (
            imu_err(&format!("{ok}0.01,0,0,0,0,0\n")),
            "imu.csv:3: 6 fields, but the header has 7",
        ),
        (imu_err(""), "imu.csv: no data rows"),
        (imu_err(ok), "imu.csv: 1 data row; an IMU log needs at least 2"),
        (
            parse_imu("imu.csv", IMU_HEADER.as_bytes(), ReadOptions::new(f64::NAN))
                .unwrap_err(),
            "max gap = NaN s must be positive",
        ),
        (
            parse_gps("gps.csv", b"t,lat_deg,lon_deg,h_m\n0,-23,-45,641\n0.1,-123,-45,641\n", ReadOptions::GPS)
                .unwrap_err(),
            "gps.csv:3:2: `lat_deg` = -123 is outside [-90, 90] deg",
        ),
        (
            parse_gps("gps.csv", b"t,lat_deg,lon_deg,h_m\n0,-23,-45,641\n0.1,-23,-45,-1e6\n", ReadOptions::GPS)
                .unwrap_err(),
            "gps.csv:3:4: `h_m` = -1000000 is outside [-2000, 1000000] m",
        ),
        (
            parse_truth(
                "truth.csv",
                b"t,lat_deg,lon_deg,h_m,vn,ve,vd,q0,q1,q2,q3,p,q,r,fx,fy,fz\n0,-23,-45,641,0,0,0,0.9,0,0,0,0,0,0,0,0,-9.8\n",
                ReadOptions::TRUTH,
            )
            .unwrap_err(),
            "truth.csv:2:8: quaternion norm 0.9 is not 1",
        ),
    ];
    for (err, expected) in &cases {
        let msg = err.to_string();
        assert!(
            msg.starts_with(expected),
            "got {msg:?}, expected {expected:?}…"
        );
    }
    // The same through a file on disk: the message names the path.
    let dir = Scratch::new("robustness");
    let (imu_path, gps_path) = (dir.join("imu.csv"), dir.join("gps.csv"));
    std::fs::write(&imu_path, format!("{IMU_HEADER}{ok}0.01,0,0,0,0,x,0\n")).unwrap();
    let msg = io::read_imu(&imu_path, ReadOptions::IMU)
        .unwrap_err()
        .to_string();
    assert_eq!(
        msg,
        format!("{}:3:6: `ay` = \"x\" is not a number", imu_path.display())
    );
    // IMU 0–1 s and GPS 5–6 s do not overlap.
    let imu: String = (0..=100)
        .map(|k| format!("{},0,0,0,0,0,-9.8\n", k as f64 * 0.01))
        .collect();
    std::fs::write(&imu_path, format!("{IMU_HEADER}{imu}")).unwrap();
    std::fs::write(
        &gps_path,
        "t,lat_deg,lon_deg,h_m\n5,-23,-45,641\n6,-23,-45,641\n",
    )
    .unwrap();
    let err = io::read_sensor_logs((&imu_path, ReadOptions::IMU), (&gps_path, ReadOptions::GPS))
        .unwrap_err();
    assert!(matches!(err, IoError::NoOverlap { .. }), "{err}");
    assert!(err.to_string().contains("do not overlap"), "{err}");
    println!(
        "{} malformed-log cases, each a located error",
        cases.len() + 2
    );
}

// ---------------------------------------------------------------- GPS outliers

/// `fixes` with `fraction` of them (seeded choice) moved `metres` in a random direction;
/// returns the moved indices, sorted.
fn add_outliers(fixes: &mut [GpsFix], fraction: f64, metres: f64, seed: u64) -> Vec<usize> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = (fraction * fixes.len() as f64).round() as usize;
    let mut picked = rand::seq::index::sample(&mut rng, fixes.len(), n).into_vec();
    picked.sort_unstable();
    for &i in &picked {
        let d: Vector3<f64> = Vector3::from_fn(|_, _| StandardNormal.sample(&mut rng));
        let d = d.normalize() * metres;
        let f = &mut fixes[i];
        let (rn, rm) = radii(f.lat);
        f.lat += d[0] / (rm + f.h);
        f.lon += d[1] / ((rn + f.h) * f.lat.cos());
        f.h -= d[2];
    }
    picked
}

#[test]
fn gps_outliers_are_gated_and_the_estimate_keeps_its_accuracy() {
    let clean_case = default_case();
    let mut case = clean_case.clone();
    let outliers = add_outliers(&mut case.log.gps, 0.01, 500.0, 42);
    let scenario = gated();
    let (_, clean) = scenario.run(clean_case, true).unwrap();
    let (run, dirty) = scenario.run(&case, true).unwrap();
    let (_, ungated) = Scenario::default().run(&case, true).unwrap();
    let rejected: Vec<f64> = run
        .innovations
        .iter()
        .filter(|i| !i.accepted)
        .map(|i| i.t)
        .collect();
    let outlier_times: Vec<f64> = outliers.iter().map(|&i| case.log.gps[i].t).collect();
    println!(
        "{} of {} fixes off by 500 m: {} rejected (clean run: {}); position RMS |N,E,D| clean {:.2} m, with outliers {:.2} m, ungated {:.2} m",
        outliers.len(),
        case.log.gps.len(),
        dirty.rejected,
        clean.rejected,
        clean.position.rms_norm(),
        dirty.position.rms_norm(),
        ungated.position.rms_norm()
    );
    assert_eq!(clean.rejected, 0, "the gate rejects clean fixes");
    assert_eq!(dirty.rejected, outliers.len());
    // Exactly the outliers are rejected (fused at their own stamps).
    assert_eq!(rejected.len(), outlier_times.len());
    for (a, b) in rejected.iter().zip(&outlier_times) {
        assert!(
            (a - b).abs() < 1e-9,
            "rejected {rejected:?}, outliers {outlier_times:?}"
        );
    }
    // A rejected fix leaves the filter as it was: the run is bit for bit the clean run
    // without those fixes …
    let mut dropped = clean_case.clone();
    let kept: Vec<GpsFix> = (0..dropped.log.gps.len())
        .filter(|i| outliers.binary_search(i).is_err())
        .map(|i| dropped.log.gps[i])
        .collect();
    dropped.log.gps = kept;
    let (without, _) = scenario.run(&dropped, true).unwrap();
    assert_eq!(without.estimates, run.estimates);
    // … and within 5 % of the clean run's accuracy on every axis (it lost 1 % of its fixes).
    for k in 0..3 {
        assert!(dirty.position.rms[k] <= 1.05 * clean.position.rms[k]);
        assert!(dirty.velocity.rms[k] <= 1.05 * clean.velocity.rms[k]);
    }
    // Without the gate the outliers do damage: the test can tell.
    assert!(ungated.position.rms_norm() > 1.2 * clean.position.rms_norm());
}

// ---------------------------------------------------------------- GPS outage

/// 1σ of the position in metres (north, east, down) of an estimate.
fn position_sigma_m(run: &FilterRun, k: usize) -> f64 {
    let e = &run.estimates[k];
    let (rn, rm) = radii(e.x[3]);
    let h = e.x[5];
    let n = e.p[(3, 3)].sqrt() * (rm + h);
    let east = e.p[(4, 4)].sqrt() * (rn + h) * e.x[3].cos();
    (n * n + east * east + e.p[(5, 5)]).sqrt()
}

/// Position 1σ (m) at `k1` of the first-order free-inertial error model, propagated from the
/// covariance of the estimate at `k0` along the estimates and the IMU's interval means:
/// δṗ = δv, δv̇ = −Ĉ [f̂×] δθ − Ĉ δb_a, δθ̇ = −[ω̂×] δθ − δb_g (the attitude error a body-frame
/// rotation vector, the biases constant), with Φ = I + A Δt per IMU step. It leaves out the
/// Earth and transport rates, the height gradient of gravity and the process noise.
fn free_inertial_sigma_m(run: &FilterRun, imu: &[ImuSample], k0: usize, k1: usize) -> f64 {
    let e = &run.estimates[k0];
    let (rn, rm) = radii(e.x[3]);
    let mut to_metres = SMatrix::<f64, NE, NE>::identity();
    to_metres[(3, 3)] = rm + e.x[5];
    to_metres[(4, 4)] = (rn + e.x[5]) * e.x[3].cos();
    to_metres[(5, 5)] = -1.0;
    let mut p = to_metres * e.p * to_metres.transpose();
    for k in k0..k1 {
        let x = &run.estimates[k].x;
        assert!((imu[k].t - run.estimates[k].t).abs() < 1e-9);
        let c = quat_to_dcm(&quat_normalize(&Vector4::new(x[6], x[7], x[8], x[9])));
        let f = (imu[k].accel + imu[k + 1].accel) * 0.5 - Vector3::new(x[13], x[14], x[15]);
        let w = (imu[k].gyro + imu[k + 1].gyro) * 0.5 - Vector3::new(x[10], x[11], x[12]);
        let mut a = SMatrix::<f64, NE, NE>::zeros();
        a.fixed_view_mut::<3, 3>(0, 6)
            .copy_from(&(-c * f.cross_matrix()));
        a.fixed_view_mut::<3, 3>(0, 12).copy_from(&(-c));
        a.fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&Matrix3::identity());
        a.fixed_view_mut::<3, 3>(6, 6)
            .copy_from(&(-w.cross_matrix()));
        a.fixed_view_mut::<3, 3>(6, 9)
            .copy_from(&(-Matrix3::identity()));
        let phi = SMatrix::<f64, NE, NE>::identity() + a * (imu[k + 1].t - imu[k].t);
        p = phi * p * phi.transpose();
    }
    (p[(3, 3)] + p[(4, 4)] + p[(5, 5)]).sqrt()
}

#[test]
fn gps_outage_coasts_on_the_imu_and_reconverges() {
    let (start, end) = (10.0, 20.0); // during the ascent (apogee ≈ 26 s)
    let full = default_case();
    let mut case = full.clone();
    case.log.gps.retain(|f| f.t < start || f.t >= end);
    let scenario = Scenario::default();
    let (clean, _) = scenario.run(full, true).unwrap();
    let (run, metrics) = scenario.run(&case, true).unwrap();
    let at = |t: f64| run.estimates.iter().position(|e| e.t >= t - 1e-9).unwrap();
    let (k0, k1) = (at(start), at(end - 0.01));
    assert!(run
        .innovations
        .iter()
        .all(|i| i.t < start - 1e-9 || i.t >= end - 1e-9));
    // Coasting: an estimate every IMU step, σ growing monotonically through the outage.
    let sigmas: Vec<f64> = (k0..=k1).map(|k| position_sigma_m(&run, k)).collect();
    assert!(
        sigmas.windows(2).all(|w| w[1] >= w[0]),
        "σ must grow while coasting"
    );
    let growth = sigmas[sigmas.len() - 1] / sigmas[0];
    let predicted = free_inertial_sigma_m(&run, &case.log.imu, k0, k1);
    // Error during the outage stays inside its 3σ (the IMU carries the solution).
    let error = |k: usize| {
        let (e, x) = (&run.estimates[k], &case.truth[k]);
        let (rn, rm) = radii(x[3]);
        Vector3::new(
            (e.x[3] - x[3]) * (rm + x[5]),
            (e.x[4] - x[4]) * (rn + x[5]) * x[3].cos(),
            e.x[5] - x[5],
        )
        .norm()
    };
    let worst_ratio = (k0..=k1)
        .map(|k| error(k) / sigmas[k - k0])
        .fold(0.0, f64::max);
    // Reconvergence: the first time after the outage from which, to the end of the run,
    // σ stays within 25 % of the clean run's σ and the error inside 3σ. (σ does not return
    // to exactly the clean value: the attitude and bias uncertainty left by the coast is
    // only slowly observable through GPS after burnout.)
    let ratio = |k: usize| position_sigma_m(&run, k) / position_sigma_m(&clean, k);
    let settled = |k: usize| ratio(k) <= 1.25 && error(k) < 3.0 * position_sigma_m(&run, k);
    let first_settled = (k1..run.estimates.len())
        .rev()
        .take_while(|&k| settled(k))
        .last()
        .expect("settled at the end of the run");
    let reconverged = run.estimates[first_settled].t - end;
    let final_ratio = ratio(run.estimates.len() - 1);
    println!(
        "10 s outage at {start}–{end} s: position σ {:.1} m → {:.1} m (×{growth:.1}; the free-inertial error model: {predicted:.2} m, ratio {:.5}); worst |error|/σ during it {worst_ratio:.2}; σ within 25 % of the clean run's and error inside 3σ from {reconverged:.2} s after the outage on (σ ratio at the end {final_ratio:.2}); whole-run position RMS {:.2} m",
        sigmas[0],
        sigmas[sigmas.len() - 1],
        sigmas[sigmas.len() - 1] / predicted,
        metrics.position.rms_norm()
    );
    // The growth is the free-inertial error model's, up to what that model leaves out over
    // the 10 s: the Coriolis and Earth-rate couplings (2Ω·T = 1.5e-3 of the errors they
    // act on), the transport rate (v/R·T < 4e-4), the height gradient of gravity
    // (g/R·T² = 1.5e-4) and the process noise (< 0.2 m in quadrature with 87 m).
    assert!(
        (sigmas[sigmas.len() - 1] / predicted - 1.0).abs() < 3e-3,
        "σ grew ×{growth} to {} m; the free-inertial error model gives {predicted} m",
        sigmas[sigmas.len() - 1]
    );
    assert!(worst_ratio < 3.0);
    // docs/cli.md: back within 25 % of the uninterrupted σ 2 s after the outage (to the
    // second it quotes).
    assert!(reconverged < 2.5, "reconverged after {reconverged} s");
    // And the estimate itself is back: error at the end inside 3σ.
    let k = run.estimates.len() - 1;
    let err = metrics.position.last.norm();
    assert!(err < 3.0 * position_sigma_m(&run, k), "final error {err} m");
}

// ---------------------------------------------------------------- long run

/// A vehicle at rest on the ground, level, heading 30°: the ideal IMU reads the earth rate
/// and minus gravity in body axes.
fn at_rest(t: f64) -> TruthSample {
    let (lat, lon, h) = ((-23.2f64).to_radians(), (-45.9f64).to_radians(), 641.0);
    let q_nb: Vector4<f64> = euler_to_quat(0.0, 0.0, 30f64.to_radians());
    let c_bn = fusekit::manifold::quat_to_dcm(&q_nb).transpose();
    TruthSample {
        t,
        lat,
        lon,
        h,
        v_ned: Vector3::zeros(),
        q_nb,
        omega_nb: Vector3::zeros(),
        f_b: c_bn * Vector3::new(0.0, 0.0, -normal_gravity(lat, h)),
        omega_ib: c_bn * earth_rate_ned(lat),
        mach: 0.0,
        alpha: 0.0,
        mass: 0.0,
        thrust: 0.0,
        on_rail: false,
    }
}

/// Seconds of 100 Hz IMU + 10 Hz GPS the long run covers: `FUSEKIT_LONG_RUN_S`, or the
/// whole hour.
fn long_run_seconds() -> f64 {
    std::env::var("FUSEKIT_LONG_RUN_S")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3600.0)
}

/// An hour of 100 Hz IMU at rest with 10 Hz GPS (`long_run_seconds`) through `scenario`'s
/// engine: P symmetric, positive definite and bounded and |q| = 1 at every minute, every
/// fix fused. One test per engine, so that they run side by side.
fn long_run(scenario: Scenario) {
    let duration = long_run_seconds();
    let truth = [at_rest(0.0), at_rest(duration)];
    // The hour's log, simulated once for the three engines' tests.
    static LOG: std::sync::OnceLock<SensorLog> = std::sync::OnceLock::new();
    let log = LOG.get_or_init(|| simulate_sensors(&truth, &SensorConfig::default()).unwrap());
    let x0 = truth_states(&truth[..1], &Vector3::zeros(), &Vector3::zeros())[0];
    let started = Instant::now();
    let mut filter = scenario
        .build_filter_at(scenario.initial_estimate(&x0), 0.0)
        .unwrap();
    let chunk = 6_000; // 60 s: check P and q every minute
    let mut checks = 0;
    let mut fused = 0;
    let mut a = 0;
    while a + 1 < log.imu.len() {
        let b = (a + chunk).min(log.imu.len() - 1);
        let fixes = fixes_in(&log.gps, filter.time(), a == 0, log.imu[b].t);
        let run = run_flight(
            &mut filter,
            &log.imu[a..=b],
            fixes,
            &scenario.gps_model(),
            log.imu[b].t,
            // Only the filter at the chunk's end is checked: no estimate recorded.
            Recording::Final,
            &mut (),
        )
        .unwrap();
        fused += run.innovations.len();
        // Symmetric (every engine symmetrises, so exactly: Cholesky reads one triangle
        // only, and would not see an asymmetry), positive definite and bounded.
        let p: SMatrix<f64, NE, NE> = filter.covariance();
        assert_eq!(p, p.transpose(), "P not symmetric at t = {}", filter.time());
        assert!(p.cholesky().is_some(), "P not SPD at t = {}", filter.time());
        let sd_h = p[(5, 5)].sqrt();
        assert!(sd_h < 10.0, "σ_h = {sd_h} m at t = {}", filter.time());
        let q = filter.estimate().fixed_rows::<4>(6).norm();
        assert!(
            (q - 1.0).abs() < 1e-12,
            "|q| = {q} at t = {}",
            filter.time()
        );
        checks += 1;
        a = b;
    }
    assert!((filter.time() - duration).abs() < 1e-6);
    assert_eq!(
        fused,
        log.gps.len(),
        "every fix fused, the one at t0 included"
    );
    println!(
        "{:?}: {duration} s at 100 Hz ({} IMU steps, {fused} GPS updates), P SPD and |q| = 1 at {checks} checks; final σ_h {:.2} m, {:.1} s of test time",
        scenario.engine,
        log.imu.len() - 1,
        filter.covariance()[(5, 5)].sqrt(),
        started.elapsed().as_secs_f64()
    );
}

#[test]
fn long_run_keeps_the_ekf_covariance_positive_definite_and_the_quaternion_unit() {
    long_run(Scenario::default());
}

#[test]
fn long_run_keeps_the_gated_eskf_covariance_positive_definite_and_the_quaternion_unit() {
    long_run(gated().with_engine(fusekit::EngineKind::Eskf));
}

#[test]
fn long_run_keeps_the_ukf_covariance_positive_definite_and_the_quaternion_unit() {
    long_run(Scenario::default().with_engine(fusekit::EngineKind::Ukf));
}

// ---------------------------------------------------------------- fuzzing

/// The fuzzers' seed: the overflowing step kept as an explicit test below came from it.
const FUZZ_SEED: u64 = 0xF0_5E_C1_7E;

/// Tokens a fuzzed CSV field is made of: numbers, edge cases and garbage.
fn field() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<f64>().prop_map(|v| v.to_string()),
        (-1e3f64..1e3).prop_map(|v| format!("{v:.3}")),
        prop::sample::select(vec![
            "", "nan", "NaN", "inf", "-inf", "1e400", "-0", "0x10", "1,5", "\"", "\"1\"", " 2 ",
            "é", "1e-400",
        ])
        .prop_map(str::to_string),
        "[ -~]{0,6}",
    ]
}

/// A CSV text: a header drawn from the known column names (and a stranger), then rows.
fn csv_text() -> impl Strategy<Value = String> {
    let names = vec![
        "t", "gx", "gy", "gz", "ax", "ay", "az", "lat_deg", "lon_deg", "h_m", "vn", "ve", "vd",
        "q0", "q1", "q2", "q3", "p", "q", "r", "fx", "fy", "fz", "extra",
    ];
    (
        prop::sample::subsequence(names, 0..=24).prop_shuffle(),
        prop::collection::vec(prop::collection::vec(field(), 0..26), 0..8),
    )
        .prop_map(|(header, rows)| {
            let mut s = header.join(",");
            for r in rows {
                s.push('\n');
                s.push_str(&r.join(","));
            }
            s
        })
}

/// What a parsed log must satisfy when the parser says Ok: non-empty, finite, strictly
/// increasing times.
fn check_times(times: &[f64]) {
    assert!(!times.is_empty());
    assert!(times.iter().all(|t| t.is_finite()));
    assert!(times.windows(2).all(|w| w[1] > w[0]));
}

fn parse_all(data: &[u8]) {
    let open = ReadOptions::new(f64::INFINITY);
    if let Ok(v) = parse_imu("fuzz", data, open) {
        check_times(&v.iter().map(|s| s.t).collect::<Vec<_>>());
        assert!(v
            .iter()
            .all(|s| s.gyro.iter().chain(&s.accel).all(|x| x.is_finite())));
    }
    if let Ok(v) = parse_gps("fuzz", data, ReadOptions::GPS) {
        check_times(&v.iter().map(|s| s.t).collect::<Vec<_>>());
    }
    if let Ok(v) = parse_truth("fuzz", data, open) {
        check_times(&v.iter().map(|s| s.t).collect::<Vec<_>>());
        // Whatever the file held, a truth read back is fit for the sensor simulation.
        simulate_sensors(
            &v,
            &SensorConfig::default()
                .with_imu_rate_hz(1.0)
                .with_gps_rate_hz(1.0),
        )
        .map(|_| ())
        .or_else(|e| match e {
            // A fuzzed trajectory can be long; only its validity is under test.
            fusekit_models::sensors::SensorError::NonFinite { .. } => Err(e),
            _ => Ok(()),
        })
        .expect("a parsed truth holds only finite values");
    }
}

proptest! {
    #![proptest_config(seeded(FUZZ_SEED, 512))]

    #[test]
    fn parser_never_panics_on_arbitrary_bytes(data in prop::collection::vec(any::<u8>(), 0..400)) {
        parse_all(&data);
    }

    #[test]
    fn parser_never_panics_on_csv_like_text(text in csv_text()) {
        parse_all(text.as_bytes());
    }
}

/// A filter step drawn by the fuzzer.
#[derive(Debug, Clone)]
enum Step {
    Predict([f64; 6], f64),
    Update([f64; 3]),
}

fn value() -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<f64>(),
        -1e3f64..1e3,
        prop::sample::select(vec![
            0.0,
            -0.0,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MAX,
            f64::MIN_POSITIVE,
            1e300,
            -1e-300,
        ]),
    ]
}

fn step() -> impl Strategy<Value = Step> {
    let dt = prop_oneof![value(), 0.0f64..0.05, Just(-0.01)];
    prop_oneof![
        (prop::array::uniform6(value()), dt).prop_map(|(u, dt)| Step::Predict(u, dt)),
        // GPS near the pad, or anything.
        prop_oneof![
            (-1e-4f64..1e-4, -1e-4f64..1e-4, -50.0f64..50.0).prop_map(|(a, b, c)| [
                (-23.2f64).to_radians() + a,
                (-45.9f64).to_radians() + b,
                641.0 + c
            ]),
            prop::array::uniform3(value()),
        ]
        .prop_map(Step::Update),
    ]
}

/// A freshly built filter of each engine at rest on the ground.
fn fresh_filters() -> Vec<InsEngine> {
    let x0 = truth_states(&[at_rest(0.0)], &Vector3::zeros(), &Vector3::zeros())[0];
    [Scenario::default(), gated()]
        .into_iter()
        .flat_map(|s| {
            fusekit::EngineKind::ALL.map(|engine| {
                let s = s
                    .clone()
                    .with_engine(engine)
                    .with_particle(fusekit::engine::ParticleConfig::default().with_particles(64));
                s.build_filter_at(x0, 0.0).unwrap()
            })
        })
        .collect()
}

proptest! {
    #![proptest_config(seeded(FUZZ_SEED, 128))]

    #[test]
    fn filter_steps_never_panic_and_failures_change_nothing(
        steps in prop::collection::vec(step(), 1..8)
    ) {
        let gps = Scenario::default().gps_model();
        for mut filter in fresh_filters() {
            for s in &steps {
                let before = (filter.time(), filter.estimate(), filter.covariance());
                let result = match s {
                    Step::Predict(u, dt) => filter.predict(&(*u).into(), *dt).map(|_| ()),
                    Step::Update(z) => filter.update(&gps, &(*z).into()).map(|_| ()),
                };
                let after = (filter.time(), filter.estimate(), filter.covariance());
                match result {
                    Err(_) => prop_assert_eq!(before, after, "failed {:?} changed the filter", s),
                    Ok(()) => {
                        prop_assert!(after.1.iter().all(|v| v.is_finite()), "estimate {:?} after {:?}", after.1, s);
                        prop_assert!(after.2.iter().all(|v| v.is_finite()), "covariance {:?} after {:?}", after.2, s);
                    }
                }
            }
        }
    }
}

/// From the fuzzing above: an accelerometer sample of -6e45 m/s² over 6 ms keeps the
/// covariance's norm finite but sends the state to 1e211 (a quaternion block of 1e167 that
/// cannot be normalised), which would make the tangent covariance NaN. Such a step is
/// rejected and leaves the filter unchanged, on every engine.
#[test]
fn a_step_that_overflows_the_state_is_rejected() {
    let u = [0.0, 0.0, 0.0, -6.183699468070829e45, 0.0, 0.0];
    for mut filter in fresh_filters() {
        let before = (filter.time(), filter.estimate(), filter.covariance());
        assert!(filter.predict(&u.into(), 0.006353620910844758).is_err());
        assert_eq!(
            before,
            (filter.time(), filter.estimate(), filter.covariance())
        );
    }
}

// ---------------------------------------------------------------- checkpoint / resume

/// Runs `filter` over `imu[..]` with GPS, checkpointing to JSON at the middle and resuming
/// from the restored copy; returns (uninterrupted, resumed) final filters and runs.
fn split_run<F>(filter: F, case: &Rd08Case, n: usize) -> ((F, FilterRun), (F, FilterRun))
where
    F: Filter<NX, NE, 6> + serde::Serialize + serde::de::DeserializeOwned + Clone,
{
    let (imu, gps) = (&case.log.imu[..=n], &case.log.gps[..]);
    let model = Scenario::default().gps_model();
    let mut whole = filter.clone();
    let all = fixes_in(gps, imu[0].t, true, imu[n].t);
    let run = run_flight(
        &mut whole,
        &imu[..=n],
        all,
        &model,
        imu[n].t,
        Recording::Every(1),
        &mut (),
    )
    .unwrap();
    let mut first = filter;
    let half = n / 2;
    let mut resumed_run = run_flight(
        &mut first,
        &imu[..=half],
        fixes_in(gps, imu[0].t, true, imu[half].t),
        &model,
        imu[half].t,
        Recording::Every(1),
        &mut (),
    )
    .unwrap();
    let json = serde_json::to_string(&first).unwrap();
    drop(first);
    let mut restored: F = serde_json::from_str(&json).unwrap();
    let second = run_flight(
        &mut restored,
        &imu[half..=n],
        fixes_in(gps, imu[half].t, false, imu[n].t),
        &model,
        imu[n].t,
        Recording::Every(1),
        &mut (),
    )
    .unwrap();
    // The second run starts with the checkpoint's estimate, already recorded.
    resumed_run
        .estimates
        .extend(second.estimates.into_iter().skip(1));
    resumed_run.innovations.extend(second.innovations);
    ((whole, run), (restored, resumed_run))
}

fn assert_bitwise_equal<F: Filter<NX, NE, 6> + serde::Serialize>(
    label: &str,
    (a, ra): &(F, FilterRun),
    (b, rb): &(F, FilterRun),
) {
    assert_eq!(
        serde_json::to_string(a).unwrap(),
        serde_json::to_string(b).unwrap(),
        "{label}: final filters differ"
    );
    assert_eq!(ra.estimates.len(), rb.estimates.len());
    for (x, y) in ra.estimates.iter().zip(&rb.estimates) {
        assert_eq!(
            estimate_bits(x),
            estimate_bits(y),
            "{label}: estimate at t = {} differs",
            x.t
        );
    }
    assert_eq!(
        ra.innovations, rb.innovations,
        "{label}: innovations differ"
    );
}

#[test]
fn checkpoint_and_resume_is_bitwise_identical() {
    let case = default_case();
    let n = 2_000; // 20 s of flight
    for engine in fusekit::EngineKind::ALL {
        let scenario = gated()
            .with_engine(engine)
            .with_particle(fusekit::engine::ParticleConfig::default().with_particles(64));
        let filter = scenario
            .build_filter_at(scenario.initial_estimate(&case.truth[0]), 0.0)
            .unwrap();
        let (whole, resumed) = split_run(filter, case, n);
        assert_bitwise_equal(engine.name(), &whole, &resumed);
    }
    // The configuration travels too.
    let text = toml::to_string(&gated()).unwrap();
    assert_eq!(Scenario::from_toml_str(&text).unwrap(), gated());
}
