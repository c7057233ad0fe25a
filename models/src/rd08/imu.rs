//! The IMU log as the framework's held input: each interval driven by the mean of the
//! samples at its two ends (what an IMU that integrates over its sample interval reports).

use fusekit::run::{InputStream, StreamError};
use nalgebra::SVector;

use crate::ins::NU;
use crate::sensors::ImuSample;

/// The IMU samples as an [`InputStream`]: the grid is their times, interval `k` is driven
/// by [`imu_input`] of samples `k` and `k + 1`.
///
/// Errors: fewer than two samples, times not finite and increasing, values not finite
/// (the stream named "input", with the sample's index).
pub fn imu_inputs(imu: &[ImuSample]) -> Result<InputStream<NU>, StreamError> {
    let times: Vec<f64> = imu.iter().map(|s| s.t).collect();
    let samples: Vec<SVector<f64, NU>> = imu.iter().map(imu_vector).collect();
    InputStream::interval_mean(&times, &samples)
}

/// One IMU sample as the INS input `[ω_ib (rad/s), f_b (m/s²)]`.
pub fn imu_vector(s: &ImuSample) -> SVector<f64, NU> {
    SVector::<f64, NU>::from_column_slice(&[
        s.gyro[0], s.gyro[1], s.gyro[2], s.accel[0], s.accel[1], s.accel[2],
    ])
}

/// The input held over the interval between two IMU samples: their mean.
pub fn imu_input(a: &ImuSample, b: &ImuSample) -> SVector<f64, NU> {
    (imu_vector(a) + imu_vector(b)) * 0.5
}

/// The last IMU time at or before `t` (within `tolerance`), or `None`: where a run that is
/// to stop at `t` can stop on the IMU grid.
pub fn last_imu_time(imu: &[ImuSample], t: f64, tolerance: f64) -> Option<f64> {
    imu.iter()
        .map(|s| s.t)
        .take_while(|&s| s <= t + tolerance)
        .last()
}
