//! What a set of episodes of one controller adds up to: success rates (success: final error
//! < 1 cm and < 1°; strict: < 1 mm and < 0.1°), median final errors, step counts, smoothness and
//! how the episodes ended. The summaries of `fusionservo-loop` and `fusionservo servo` both use it.

use crate::episode::{EpisodeMetrics, StopReason};
use serde::ser::SerializeMap;
use serde::{Serialize, Serializer};
use std::fmt;

/// The aggregate of the episodes of one controller.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Aggregate {
    /// Number of episodes.
    pub episodes: usize,
    /// Fraction of successful episodes.
    pub success_rate: f64,
    /// Fraction of strictly successful episodes.
    pub strict_success_rate: f64,
    /// Median final translation error, m.
    pub median_final_translation_error_m: f64,
    /// Median final rotation error, rad.
    pub median_final_rotation_error_rad: f64,
    /// Median final pixel MSE (seed 000 eq. 7).
    pub median_final_pixel_mse: f64,
    /// Mean number of steps.
    pub mean_steps: f64,
    /// Median settling step to 1 cm and 1° over the episodes that settled; None if none did.
    pub median_steps_to_1cm_1deg: Option<f64>,
    /// Mean over the episodes of the sign changes summed over the six twist channels.
    pub mean_sign_changes: f64,
    /// How many episodes ended for each reason, in order of first appearance.
    #[serde(serialize_with = "as_map")]
    pub stop_reasons: Vec<(StopReason, usize)>,
}

fn as_map<S: Serializer>(counts: &[(StopReason, usize)], s: S) -> Result<S::Ok, S::Error> {
    let mut map = s.serialize_map(Some(counts.len()))?;
    for (reason, n) in counts {
        map.serialize_entry(reason.as_str(), n)?;
    }
    map.end()
}

/// The median as numpy computes it: the mean of the two middle values of an even count, NaN if
/// any value is NaN.
fn median(mut values: Vec<f64>) -> f64 {
    if values.iter().any(|v| v.is_nan()) {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let n = values.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => values[n / 2],
        _ => (values[n / 2 - 1] + values[n / 2]) / 2.0,
    }
}

fn mean(values: impl ExactSizeIterator<Item = f64>) -> f64 {
    let n = values.len() as f64;
    values.sum::<f64>() / n
}

impl Aggregate {
    /// The aggregate of the metrics of at least one episode.
    pub fn of(metrics: &[EpisodeMetrics]) -> Result<Aggregate, String> {
        if metrics.is_empty() {
            return Err("an aggregate needs the metrics of at least one episode, got none".into());
        }
        let rate = |ok: fn(&EpisodeMetrics) -> bool| metrics.iter().filter(|m| ok(m)).count() as f64 / metrics.len() as f64;
        let med = |f: fn(&EpisodeMetrics) -> f64| median(metrics.iter().map(f).collect());
        let settled: Vec<f64> = metrics.iter().filter_map(|m| m.steps_to_1cm_1deg).map(|s| s as f64).collect();
        let mut stop_reasons: Vec<(StopReason, usize)> = Vec::new();
        for m in metrics {
            match stop_reasons.iter_mut().find(|(r, _)| *r == m.stop_reason) {
                Some((_, n)) => *n += 1,
                None => stop_reasons.push((m.stop_reason, 1)),
            }
        }
        Ok(Aggregate {
            episodes: metrics.len(),
            success_rate: rate(|m| m.success),
            strict_success_rate: rate(|m| m.strict_success),
            median_final_translation_error_m: med(|m| m.final_translation_error_m),
            median_final_rotation_error_rad: med(|m| m.final_rotation_error_rad),
            median_final_pixel_mse: med(|m| m.final_pixel_mse),
            mean_steps: mean(metrics.iter().map(|m| m.steps as f64)),
            median_steps_to_1cm_1deg: (!settled.is_empty()).then(|| median(settled)),
            mean_sign_changes: mean(metrics.iter().map(|m| m.sign_changes.iter().sum::<usize>() as f64)),
            stop_reasons,
        })
    }
}

impl fmt::Display for Aggregate {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} episodes success_rate={:.3} strict_success_rate={:.3}",
            self.episodes, self.success_rate, self.strict_success_rate
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(stop_reason: StopReason, te: f64, steps: usize, settle: Option<usize>, success: bool) -> EpisodeMetrics {
        EpisodeMetrics {
            stop_reason,
            steps,
            final_translation_error_m: te,
            final_rotation_error_rad: te / 10.0,
            final_pixel_mse: te * 100.0,
            steps_to_1cm_1deg: settle,
            steps_to_1mm_01deg: None,
            sign_changes: [steps % 3, 1, 0, 0, 0, 0],
            total_variation: [0.0; 6],
            success,
            strict_success: false,
        }
    }

    #[test]
    fn aggregate_is_numpys_median_and_mean_with_first_seen_stop_order() {
        let metrics = [
            episode(StopReason::MaxSteps, 0.4, 10, None, false),
            episode(StopReason::Converged, 0.001, 20, Some(7), true),
            episode(StopReason::Converged, 0.002, 30, Some(10), true),
            episode(StopReason::Collision, 0.1, 41, None, false),
        ];
        let a = Aggregate::of(&metrics).unwrap();
        assert_eq!((a.episodes, a.success_rate, a.strict_success_rate), (4, 0.5, 0.0));
        // numpy.median([0.4, 0.001, 0.002, 0.1]) = (0.002 + 0.1) / 2
        assert_eq!(a.median_final_translation_error_m, (0.002 + 0.1) / 2.0);
        assert_eq!(a.median_final_pixel_mse, (0.002 * 100.0 + 0.1 * 100.0) / 2.0);
        assert_eq!(a.mean_steps, 25.25);
        assert_eq!(a.median_steps_to_1cm_1deg, Some(8.5));
        // sign changes per episode: 10%3+1, 20%3+1, 30%3+1, 41%3+1 = 2, 3, 1, 3
        assert_eq!(a.mean_sign_changes, 2.25);
        assert_eq!(a.stop_reasons, vec![(StopReason::MaxSteps, 1), (StopReason::Converged, 2), (StopReason::Collision, 1)]);
        let json = serde_json::to_value(&a).unwrap();
        assert_eq!(json["stop_reasons"], serde_json::json!({"max_steps": 1, "converged": 2, "collision": 1}));
        assert_eq!(a.to_string(), "4 episodes success_rate=0.500 strict_success_rate=0.000");
    }

    #[test]
    fn odd_counts_none_settled_nan_and_empty() {
        let a = Aggregate::of(&[episode(StopReason::MaxSteps, 0.3, 5, None, false)]).unwrap();
        assert_eq!((a.median_final_translation_error_m, a.median_steps_to_1cm_1deg), (0.3, None));
        let nan = Aggregate::of(&[episode(StopReason::MaxSteps, f64::NAN, 5, None, false), episode(StopReason::MaxSteps, 1.0, 5, None, false)]);
        assert!(nan.unwrap().median_final_translation_error_m.is_nan());
        assert!(Aggregate::of(&[]).unwrap_err().contains("at least one episode"));
    }
}
