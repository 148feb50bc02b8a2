//! Fig. 10's numbers: beneficial morphology changes per interval of generations, summarised
//! across each group's runs by the 25th, 50th and 75th percentiles and the share of runs with at
//! least one change.

use super::Group;
use super::stats::percentile;

/// One interval of one group.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct IntervalStats {
    /// First and last generation of the interval (inclusive).
    pub(crate) from: u64,
    pub(crate) to: u64,
    /// Runs that reach the interval's last generation.
    pub(crate) runs: usize,
    /// 25th, 50th and 75th percentiles of the runs' change counts (linear interpolation, as
    /// numpy's default).
    pub(crate) quartiles: [f64; 3],
    /// Fraction of the runs with at least one change in the interval.
    pub(crate) share_changing: f64,
}

/// Per group (in group order), its intervals.
pub(crate) struct ChangeSummary {
    pub(crate) interval: u64,
    pub(crate) groups: Vec<Vec<IntervalStats>>,
}

impl ChangeSummary {
    /// Bins each run's changes into intervals 1..=w, w+1..=2w, … up to the group's longest
    /// run (the last interval may be shorter). A run counts in an interval only if it reaches
    /// the interval's end, so an unfinished run does not read as "no change".
    pub(crate) fn of(groups: &[Group], interval: u64) -> ChangeSummary {
        let interval = interval.max(1);
        let groups = groups
            .iter()
            .map(|g| {
                let longest = g.runs.iter().map(|r| r.last).max().unwrap_or(0);
                let mut out = Vec::new();
                let mut from = 1;
                while from <= longest {
                    let to = (from + interval - 1).min(longest);
                    let counts: Vec<f64> = g
                        .runs
                        .iter()
                        .filter(|r| r.last >= to)
                        .map(|r| {
                            r.changes
                                .iter()
                                .filter(|&&c| (from..=to).contains(&c))
                                .count() as f64
                        })
                        .collect();
                    if !counts.is_empty() {
                        out.push(IntervalStats {
                            from,
                            to,
                            runs: counts.len(),
                            quartiles: [25.0, 50.0, 75.0].map(|q| percentile(&counts, q)),
                            share_changing: counts.iter().filter(|&&c| c > 0.0).count() as f64
                                / counts.len() as f64,
                        });
                    }
                    from = to + 1;
                }
                out
            })
            .collect();
        ChangeSummary { interval, groups }
    }
}
