//! What the runner consumes: a held input stream and time-stamped measurement streams.

use nalgebra::SVector;

use crate::engine::{Filter, Gate, Innovation};
use crate::error::{FilterError, Result};
use crate::model::MeasurementModel;

use super::{InnovationSummary, StreamError};

/// An input held over the intervals of a time grid: `inputs[k]` drives the model from
/// `grid[k]` to `grid[k + 1]` (so `grid` has one time more than `inputs`).
///
/// ```
/// use fusekit::run::InputStream;
/// use nalgebra::SVector;
///
/// let t = [0.0, 0.1, 0.2];
/// let gyro = [1.0, 3.0, 5.0].map(SVector::<f64, 1>::new);
/// let held = InputStream::zero_order_hold(&t, &gyro).unwrap(); // u = 1 then 3
/// let mean = InputStream::interval_mean(&t, &gyro).unwrap(); // u = 2 then 4
/// assert_eq!((held.inputs()[1][0], mean.inputs()[1][0]), (3.0, 4.0));
/// assert_eq!(held.span(), (0.0, 0.2));
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct InputStream<const U: usize> {
    grid: Vec<f64>,
    inputs: Vec<SVector<f64, U>>,
}

impl<const U: usize> InputStream<U> {
    /// The stream from its grid and the input held over each interval.
    ///
    /// Errors ([`StreamError`], stream "input"): fewer than two grid times,
    /// `grid.len() ≠ inputs.len() + 1`, a time that is not finite or not after the one
    /// before, an input that is not finite.
    pub fn new(
        grid: Vec<f64>,
        inputs: Vec<SVector<f64, U>>,
    ) -> std::result::Result<Self, StreamError> {
        let invalid = |index: usize, what: String| StreamError {
            stream: "input".into(),
            index,
            what,
        };
        if grid.len() < 2 || grid.len() != inputs.len() + 1 {
            return Err(invalid(
                0,
                format!(
                    "{} grid times for {} inputs: the grid needs one time more than the inputs, and at least two",
                    grid.len(),
                    inputs.len()
                ),
            ));
        }
        check_times(&grid).map_err(|(index, what)| invalid(index, what))?;
        if let Some(index) = inputs.iter().position(|u| u.iter().any(|v| !v.is_finite())) {
            return Err(invalid(
                index,
                format!("input {:?} is not finite", inputs[index].as_slice()),
            ));
        }
        Ok(Self { grid, inputs })
    }

    /// Samples `samples[k]` at `times[k]`, each held until the next time (zero-order hold;
    /// the last sample only closes the grid).
    pub fn zero_order_hold(
        times: &[f64],
        samples: &[SVector<f64, U>],
    ) -> std::result::Result<Self, StreamError> {
        Self::check_pairs(times, samples)?;
        let held = samples[..samples.len().saturating_sub(1)].to_vec();
        Self::new(times.to_vec(), held)
    }

    /// Samples at `times`, each interval driven by the mean of the samples at its two ends
    /// (what a sensor that integrates over its sample interval reports).
    pub fn interval_mean(
        times: &[f64],
        samples: &[SVector<f64, U>],
    ) -> std::result::Result<Self, StreamError> {
        Self::check_pairs(times, samples)?;
        let means = samples.windows(2).map(|w| (w[0] + w[1]) * 0.5).collect();
        Self::new(times.to_vec(), means)
    }

    fn check_pairs(
        times: &[f64],
        samples: &[SVector<f64, U>],
    ) -> std::result::Result<(), StreamError> {
        if times.len() != samples.len() {
            return Err(StreamError {
                stream: "input".into(),
                index: times.len().min(samples.len()),
                what: format!("{} times for {} samples", times.len(), samples.len()),
            });
        }
        Ok(())
    }

    /// The grid times (one more than the inputs).
    pub fn grid(&self) -> &[f64] {
        &self.grid
    }

    /// The input held over each interval.
    pub fn inputs(&self) -> &[SVector<f64, U>] {
        &self.inputs
    }

    /// The first and last grid times.
    pub fn span(&self) -> (f64, f64) {
        (self.grid[0], self.grid[self.grid.len() - 1])
    }
}

/// Checks that `times` are finite and strictly increasing: `Err((index, what))`.
pub(crate) fn check_times(times: &[f64]) -> std::result::Result<(), (usize, String)> {
    for (i, &t) in times.iter().enumerate() {
        if !t.is_finite() {
            return Err((i, format!("time {t} is not finite")));
        }
        if i > 0 && t <= times[i - 1] {
            return Err((
                i,
                format!(
                    "time {t} s is not after the previous one, {} s",
                    times[i - 1]
                ),
            ));
        }
    }
    Ok(())
}

/// A stream of time-stamped measurements of one model, as the runner sees it: the
/// measurement type and size stay inside the implementation, so streams of different
/// models and sizes run side by side as `&mut dyn MeasurementSource<F, N, D, U>`.
///
/// [`Stream`] implements it for any [`MeasurementModel`]; implement it yourself for a
/// measurement whose model changes from sample to sample.
pub trait MeasurementSource<F, const N: usize, const D: usize, const U: usize> {
    /// The stream's name (in errors and records).
    fn name(&self) -> &str;

    /// The measurement size (the NIS's degrees of freedom).
    fn dof(&self) -> usize;

    /// The stamps, finite and strictly increasing.
    fn times(&self) -> &[f64];

    /// Checks sample `index`'s value (finite) before the run: `Err(what)`.
    fn check(&self, index: usize) -> std::result::Result<(), String>;

    /// Fuses sample `index` into `filter` (already propagated to its stamp).
    fn update(&mut self, filter: &mut F, index: usize) -> Result<InnovationSummary>;
}

/// Measurements `values[k]` of `model` at `times[k]`, with an optional gate of their own.
/// Every innovation (accepted or gated) is kept, full, in [`Stream::innovations`].
///
/// ```
/// use fusekit::run::Stream;
/// use fusekit::{MeasurementModel, Scalar};
/// use nalgebra::{SMatrix, SVector};
///
/// struct Position;
/// impl MeasurementModel<2, 1> for Position {
///     fn measure<S: Scalar>(&self, x: &SVector<S, 2>) -> SVector<S, 1> { SVector::<S, 1>::new(x[0]) }
///     fn noise(&self) -> SMatrix<f64, 1, 1> { SMatrix::<f64, 1, 1>::new(0.01) }
/// }
/// let z = vec![SVector::<f64, 1>::new(0.9), SVector::<f64, 1>::new(1.1)];
/// let stream = Stream::new("position", Position, vec![0.5, 1.0], z).unwrap();
/// assert_eq!((stream.name(), stream.len()), ("position", 2));
/// assert!(Stream::new("position", Position, vec![1.0, 0.5], vec![SVector::<f64, 1>::zeros(); 2]).is_err());
/// ```
#[derive(Debug, Clone)]
pub struct Stream<H, const M: usize> {
    name: String,
    model: H,
    times: Vec<f64>,
    values: Vec<SVector<f64, M>>,
    gate: Gate,
    innovations: Vec<Innovation<M>>,
}

impl<H, const M: usize> Stream<H, M> {
    /// A stream named `name` of `model`'s measurements `values` at `times`.
    ///
    /// Errors ([`StreamError`]): as many times as values, times finite and
    /// strictly increasing. Values are checked by the run (finite), which names the sample.
    pub fn new(
        name: impl Into<String>,
        model: H,
        times: Vec<f64>,
        values: Vec<SVector<f64, M>>,
    ) -> std::result::Result<Self, StreamError> {
        let name = name.into();
        if times.len() != values.len() {
            return Err(StreamError {
                stream: name,
                index: times.len().min(values.len()),
                what: format!("{} times for {} values", times.len(), values.len()),
            });
        }
        if let Err((index, what)) = check_times(&times) {
            return Err(StreamError {
                stream: name,
                index,
                what,
            });
        }
        Ok(Self {
            name,
            model,
            times,
            values,
            gate: Gate::Filter,
            innovations: Vec::new(),
        })
    }

    /// The same stream gated at the χ²(`M`) quantile of `probability`, whatever the
    /// filter's own gate.
    pub fn with_gate_probability(mut self, probability: f64) -> Result<Self> {
        self.gate = Gate::probability(probability, M)?;
        Ok(self)
    }

    /// The same stream with an explicit [`Gate`] (e.g. [`Gate::Off`] for a
    /// pseudo-measurement).
    pub fn with_gate(mut self, gate: Gate) -> Self {
        self.gate = gate;
        self
    }

    /// The stream's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The measurement model.
    pub fn model(&self) -> &H {
        &self.model
    }

    /// The stamps.
    pub fn times(&self) -> &[f64] {
        &self.times
    }

    /// The measurements.
    pub fn values(&self) -> &[SVector<f64, M>] {
        &self.values
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.times.len()
    }

    /// True when the stream has no sample.
    pub fn is_empty(&self) -> bool {
        self.times.is_empty()
    }

    /// The innovations of every run it took part in, in the order fused (accepted and
    /// gated).
    pub fn innovations(&self) -> &[Innovation<M>] {
        &self.innovations
    }

    /// Takes the innovations out (the stream keeps none).
    pub fn take_innovations(&mut self) -> Vec<Innovation<M>> {
        std::mem::take(&mut self.innovations)
    }
}

impl<F, H, const N: usize, const D: usize, const U: usize, const M: usize>
    MeasurementSource<F, N, D, U> for Stream<H, M>
where
    F: Filter<N, D, U>,
    H: MeasurementModel<N, M>,
{
    fn name(&self) -> &str {
        &self.name
    }

    fn dof(&self) -> usize {
        M
    }

    fn times(&self) -> &[f64] {
        &self.times
    }

    fn check(&self, index: usize) -> std::result::Result<(), String> {
        let z = &self.values[index];
        if z.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(format!("value {:?} is not finite", z.as_slice()))
        }
    }

    #[inline]
    fn update(&mut self, filter: &mut F, index: usize) -> Result<InnovationSummary> {
        let z = self.values.get(index).ok_or(FilterError::InvalidConfig {
            what: format!("stream {:?} has no sample {index}", self.name),
        })?;
        let innovation = filter.update_gated(&self.model, z, self.gate)?;
        let summary = InnovationSummary {
            t: innovation.t,
            index,
            nis: innovation.nis,
            accepted: innovation.accepted,
        };
        self.innovations.push(innovation);
        Ok(summary)
    }
}
