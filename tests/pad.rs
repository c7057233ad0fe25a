//! The pad alignment's pieces: the static truth before ignition, its pseudo-measurement
//! models (through the conformance suite), its configuration errors, and one aligned
//! flight against the cold start.

use fusekit::testing::{check_measurement_model, Tolerance};
use fusekit_models::earth::{earth_rate_ned, normal_gravity};
use fusekit_models::ins::quaternion;
use fusekit_models::rd08::pad::{
    known_position, pad_truth, PadAlignment, RailAttitude, ZeroVelocity,
};
use fusekit_models::rd08::{CaseError, Rd08Case, Scenario};
use nalgebra::Vector3;

use crate::common::rd08::{case, flight};

fn scenario(duration_s: f64) -> Scenario {
    Scenario::default().with_duration_s(duration_s)
}

#[test]
fn the_pad_truth_is_static_and_reads_gravity_and_earth_rate() {
    let first = &flight(2.0).samples[0];
    let pad = pad_truth(first, 3.0, 100.0);
    assert_eq!(pad.len(), 300);
    assert!((pad[0].t - (first.t - 3.0)).abs() < 1e-12);
    assert!((pad[299].t - (first.t - 0.01)).abs() < 1e-12);
    for s in &pad {
        assert_eq!(s.v_ned, Vector3::zeros());
        assert_eq!(s.omega_nb, Vector3::zeros());
        assert_eq!(
            (s.lat, s.lon, s.h, s.q_nb),
            (first.lat, first.lon, first.h, first.q_nb)
        );
        // The accelerometers read the reaction to gravity, the gyros the Earth's rotation.
        let g = normal_gravity(first.lat, first.h);
        assert!((s.f_b.norm() - g).abs() < 1e-12, "|f| = {}", s.f_b.norm());
        let w = earth_rate_ned(first.lat).norm();
        assert!((s.omega_ib.norm() - w).abs() < 1e-15);
    }
}

#[test]
fn pseudo_measurements_pass_the_conformance_suite() {
    let case = case(6.0);
    let states: Vec<_> = [0, 40, 300, 500].iter().map(|&k| case.truth[k]).collect();
    let rail = RailAttitude {
        q_rail: quaternion(&case.truth[0]),
        sigma: 1f64.to_radians(),
    };
    let tol = Tolerance::default();
    // At the rail attitude itself (the small-angle branch of the log) and away from it.
    assert_eq!(
        check_measurement_model(&rail, &states, tol)
            .unwrap()
            .samples,
        4
    );
    let zupt = ZeroVelocity { sigma: 0.01 };
    assert_eq!(
        check_measurement_model(&zupt, &states, tol)
            .unwrap()
            .samples,
        4
    );
    let x0 = &case.truth[0];
    let fix = known_position(x0[3], x0[5], 1.0);
    assert_eq!(
        check_measurement_model(&fix, &states, tol).unwrap().samples,
        4
    );
    // 1 m north and east in radians at the site.
    let (rn, rm) = fusekit_models::earth::radii(x0[3]);
    assert!((fix.sigma[0] * (rm + x0[5]) - 1.0).abs() < 1e-12);
    assert!((fix.sigma[1] * (rn + x0[5]) * x0[3].cos() - 1.0).abs() < 1e-12);
}

#[test]
fn bad_pad_configurations_and_missing_data_are_errors() {
    for toml in [
        "[pad]\nduration_s = -1.0\n",
        "[pad]\nduration_s = 10.0\nrate_hz = 0.0\n",
        "[pad]\nduration_s = 10.0\nattitude_sigma_deg = -1.0\n",
    ] {
        let err = Scenario::from_toml_str(toml).unwrap_err().to_string();
        assert!(err.contains("pad"), "{toml:?}: {err}");
    }
    assert_eq!(
        Scenario::from_toml_str("[pad]\nduration_s = 30.0\n")
            .unwrap()
            .pad,
        PadAlignment::default().with_duration_s(30.0)
    );
    // Logs that start at ignition cannot be aligned for 30 s before it.
    let cold = scenario(2.0);
    let case = case(cold.duration_s);
    let from_logs = Rd08Case::from_logs(
        &case.flight.samples,
        &case.log.imu,
        case.log.gps.clone(),
        (case.log.true_gyro_bias, case.log.true_accel_bias),
    )
    .unwrap();
    let mut aligned = cold.clone();
    aligned.pad.duration_s = 30.0;
    match aligned.run(&from_logs, true) {
        Err(CaseError::NoPadData {
            wait,
            needed,
            first,
        }) => {
            assert_eq!((wait, needed, first), (30.0, -30.0, 0.0));
        }
        other => panic!("expected NoPadData, got {:?}", other.map(|r| r.1)),
    }
}

#[test]
fn an_aligned_flight_starts_calibrated() {
    let cold = scenario(10.0);
    let mut aligned = cold.clone();
    aligned.pad.duration_s = 20.0;
    let (cold_case, aligned_case) = (
        case(cold.duration_s),
        aligned.sense(flight(cold.duration_s).clone()).unwrap(),
    );
    // The aligned log holds the wait: 20 s more IMU, the same truth from ignition.
    assert_eq!(aligned_case.log.imu.len(), cold_case.log.imu.len() + 2000);
    assert_eq!(aligned_case.truth, cold_case.truth);
    let (run_cold, m_cold) = cold.run(cold_case, true).unwrap();
    let (run, m) = aligned.run(&aligned_case, true).unwrap();
    assert_eq!(run.pad.updates, 200, "10 Hz for 20 s");
    assert_eq!(run.pad.rejected, 0);
    assert_eq!(
        run.estimates[0].t, run_cold.estimates[0].t,
        "estimates start at ignition"
    );
    // At ignition the biases are known: the gyro bias σ is far below the cold start's.
    let sd = |p: &nalgebra::SMatrix<f64, 15, 15>, k: usize| p[(k, k)].sqrt();
    for k in 9..12 {
        assert!(sd(&run.estimates[0].p, k) < 0.1 * sd(&run_cold.estimates[0].p, k));
    }
    println!(
        "10 s of flight: gyro bias RMS cold {:.4} °/s, aligned {:.4} °/s; attitude RMS {:.3}° / {:.3}°",
        m_cold.gyro_bias.rms_norm().to_degrees(),
        m.gyro_bias.rms_norm().to_degrees(),
        m_cold.attitude_deg.rms_norm(),
        m.attitude_deg.rms_norm()
    );
    assert!(m.gyro_bias.rms_norm() < 0.1 * m_cold.gyro_bias.rms_norm());
    assert!(m.attitude_deg.rms_norm() < 0.1 * m_cold.attitude_deg.rms_norm());
}

/// A GPS fix stamped before its predecessor — in the pad wait, or in flight — is refused
/// before anything runs, naming the fix by its index in the log and both times: nothing is
/// fused out of order, and nothing is counted away as a pad fix.
#[test]
fn a_gps_fix_stamped_before_its_predecessor_is_refused_with_its_place() {
    use fusekit::run::RunError;
    let mut aligned = scenario(2.0);
    aligned.pad.duration_s = 2.0;
    let case = aligned.sense(flight(aligned.duration_s).clone()).unwrap();
    let ignition = case.flight.samples[0].t;
    let gps = &case.log.gps;
    let in_wait = gps.iter().position(|f| f.t > ignition - 1.0).unwrap();
    let in_flight = gps.iter().position(|f| f.t > ignition + 0.5).unwrap();
    assert!(in_wait >= 1 && gps[in_wait].t < ignition && in_flight > in_wait + 1);
    // A flight fix stamped back into the wait, and a flight fix a little stale.
    let stamps = [
        (in_wait, gps[in_wait - 1].t - 0.05),
        (in_flight, gps[in_flight - 1].t - 0.05),
        (in_flight, ignition - 0.5),
    ];
    for (k, t) in stamps {
        let mut stale = case.clone();
        stale.log.gps[k].t = t;
        let previous = stale.log.gps[k - 1].t;
        match aligned.run(&stale, true) {
            Err(CaseError::Run(e)) => match *e {
                RunError::InvalidSample {
                    ref stream,
                    index,
                    ref what,
                } => {
                    assert_eq!((stream.as_str(), index), ("gps", k), "{e}");
                    let wanted = format!("time {t} s is not after the previous one, {previous} s");
                    assert_eq!(what, &wanted);
                }
                ref other => panic!("fix {k} at {t} s: {other}"),
            },
            other => panic!(
                "fix {k} at {t} s: expected a refusal, got {:?}",
                other.map(|r| r.0.gps_unused)
            ),
        }
    }
    // The log as simulated flies.
    assert!(aligned.run(&case, true).is_ok());
}

/// After a pad wait the comparison's fixed-lag and IMM rows start from the same alignment
/// as the filter's row: the pad is flown once per row with the sensor's noise (the IMM's
/// boost mode starts from the coast mode's alignment at ignition, not from an alignment of
/// its own with an inflated accelerometer σ), so their pad reports are the filter's.
#[test]
fn the_fixed_lag_and_imm_rows_start_from_the_filters_alignment() {
    use fusekit::EngineKind;
    let mut aligned = scenario(3.0)
        .with_engine(EngineKind::Eskf)
        .with_fixed_lag_s(Some(1.0))
        .with_imm(Some(fusekit_models::rd08::imm::ImmModes::default()));
    aligned.pad.duration_s = 5.0;
    let case = aligned.sense(flight(aligned.duration_s).clone()).unwrap();
    let runs = aligned
        .compare(&case, &[EngineKind::Eskf], &mut ())
        .unwrap();
    let labels: Vec<&str> = runs.iter().map(|r| r.label.as_str()).collect();
    assert_eq!(
        labels,
        [
            "ESKF + GPS",
            "ESKF + GPS + FL 1 s",
            "ESKF + GPS + IMM",
            "INS only"
        ]
    );
    assert!(runs[0].run.pad.updates > 0);
    for row in &runs[1..3] {
        assert_eq!(row.run.pad, runs[0].run.pad, "{}", row.label);
        assert_eq!(row.run.gps_unused, runs[0].run.gps_unused, "{}", row.label);
        assert_eq!(row.run.estimates.len(), runs[0].run.estimates.len());
    }
    // At ignition the IMM (all its weight on the boost mode) holds the filter's alignment.
    let (filter, imm) = (&runs[0].run.estimates[0], &runs[2].run.estimates[0]);
    assert_eq!(filter.t, imm.t);
    let off = (filter.x - imm.x).amax();
    assert!(
        off < 1e-12,
        "IMM at ignition off the filter's alignment by {off:e}"
    );
}
