//! Every statistic a report computes, in one place:
//!
//! * the two-sided Mann–Whitney U test exactly as `scipy.stats.mannwhitneyu(x, y)` computes it by
//!   default (scipy 1.16), so that a report's p-values are the ones a researcher would get from
//!   the paper's Python tooling: the exact null distribution when a sample has at most 8 values
//!   and nothing is tied, otherwise the normal approximation with the tie correction and the
//!   continuity correction (`tests/golden/scipy_mwu/` holds scipy's own numbers);
//! * percentiles as numpy's default computes them ([`percentile`]);
//! * the mean with its standard error ([`mean_sem`]), as the paper's Fig. 6 band;
//! * the Gaussian kernel density of the Fig. 7 violins, with scipy's bandwidth ([`kde`]);
//! * Pearson's r of Fig. 9 ([`pearson`]).

/// Which null distribution gave the p-value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// The exact distribution of U.
    Exact,
    /// The normal approximation (tie and continuity corrected).
    Asymptotic,
}

impl Method {
    /// The method's name in `stats.csv`, as scipy's `method` argument spells it.
    pub fn name(self) -> &'static str {
        match self {
            Method::Exact => "exact",
            Method::Asymptotic => "asymptotic",
        }
    }
}

/// A test's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MannWhitney {
    /// U of the first sample (scipy's `statistic`): the number of (x, y) pairs with x > y,
    /// ties counting one half.
    pub u: f64,
    /// Two-sided p-value.
    pub p: f64,
    /// How p was computed.
    pub method: Method,
}

/// Average ranks (1-based) of `values`, and the sizes of the groups of tied values.
fn ranks(values: &[f64]) -> (Vec<f64>, Vec<usize>) {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
    let mut ranks = vec![0.0; values.len()];
    let mut ties = Vec::new();
    let mut i = 0;
    while i < order.len() {
        let mut j = i + 1;
        while j < order.len() && values[order[j]] == values[order[i]] {
            j += 1;
        }
        // Positions i..j (0-based) share the average of ranks i+1..=j.
        let average = (i + 1 + j) as f64 / 2.0;
        for &k in &order[i..j] {
            ranks[k] = average;
        }
        ties.push(j - i);
        i = j;
    }
    (ranks, ties)
}

/// P(U ≥ u) under the null for samples of sizes `m` and `n` (no ties): the counts of U are the
/// coefficients of the Gaussian binomial ∏ᵢ₌₁..ₘ (1 − q^(n+i)) / (1 − qⁱ), all integers.
fn exact_sf(u: f64, m: usize, n: usize) -> f64 {
    let max = m * n;
    let mut c = vec![0.0f64; max + 1];
    c[0] = 1.0;
    for i in 1..=m {
        // × (1 − q^(n+i))
        for k in (n + i..=max).rev() {
            c[k] -= c[k - n - i];
        }
        // ÷ (1 − qⁱ)
        for k in i..=max {
            c[k] += c[k - i];
        }
    }
    let total: f64 = c.iter().sum();
    let from = u.ceil().max(0.0) as usize;
    let tail: f64 = c.iter().skip(from).sum();
    tail / total
}

/// The two-sided test of `x` against `y`; `None` when a sample is empty.
pub fn mann_whitney(x: &[f64], y: &[f64]) -> Option<MannWhitney> {
    let (n1, n2) = (x.len(), y.len());
    if n1 == 0 || n2 == 0 {
        return None;
    }
    let all: Vec<f64> = x.iter().chain(y).copied().collect();
    let (r, ties) = ranks(&all);
    let r1: f64 = r[..n1].iter().sum();
    let u1 = r1 - (n1 * (n1 + 1)) as f64 / 2.0;
    let u2 = (n1 * n2) as f64 - u1;
    let u = u1.max(u2);
    let tied = ties.iter().any(|&t| t > 1);
    let (p, method) = if (n1 > 8 && n2 > 8) || tied {
        let (a, b, n) = (n1 as f64, n2 as f64, (n1 + n2) as f64);
        let tie_term: f64 = ties.iter().map(|&t| (t * t * t - t) as f64).sum();
        let s = (a * b / 12.0 * ((n + 1.0) - tie_term / (n * (n - 1.0)))).sqrt();
        let z = (u - a * b / 2.0 - 0.5) / s;
        // 2 · Φ̄(z) = erfc(z / √2); all values tied gives s = 0 and p = 1.
        let p = if s > 0.0 {
            libm::erfc(z / std::f64::consts::SQRT_2)
        } else {
            1.0
        };
        (p, Method::Asymptotic)
    } else {
        (2.0 * exact_sf(u, n1.min(n2), n1.max(n2)), Method::Exact)
    };
    Some(MannWhitney {
        u: u1,
        p: p.clamp(0.0, 1.0),
        method,
    })
}

/// The q-th percentile with linear interpolation between order statistics (numpy's default,
/// R's type 7). `values` must not be empty.
pub fn percentile(values: &[f64], q: f64) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let pos = q / 100.0 * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

/// Mean and standard error (population sd / √n, as the paper's Fig. 6) of `v`.
pub fn mean_sem(v: &[f64]) -> Option<(f64, f64)> {
    if v.is_empty() {
        return None;
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
    Some((mean, var.sqrt() / n.sqrt()))
}

/// A Gaussian kernel density estimate with scipy's `gaussian_kde(bw_method=factor)` bandwidth:
/// the kernel's sd is `factor` times the sample sd (ddof 1). None for fewer than two distinct
/// values.
pub fn kde(values: &[f64], factor: f64) -> Option<impl Fn(f64) -> f64 + '_> {
    let n = values.len() as f64;
    if values.len() < 2 {
        return None;
    }
    let mean = values.iter().sum::<f64>() / n;
    let sd = (values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0)).sqrt();
    if sd <= 0.0 {
        return None;
    }
    let h = factor * sd;
    Some(move |x: f64| {
        values
            .iter()
            .map(|v| libm::exp(-0.5 * ((x - v) / h) * ((x - v) / h)))
            .sum::<f64>()
            / (n * h * (2.0 * std::f64::consts::PI).sqrt())
    })
}

/// Pearson's r, or None when either variable is constant.
pub fn pearson(points: &[(f64, f64)]) -> Option<f64> {
    let n = points.len() as f64;
    if points.len() < 2 {
        return None;
    }
    let (mx, my) = (
        points.iter().map(|p| p.0).sum::<f64>() / n,
        points.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let sxx: f64 = points.iter().map(|p| (p.0 - mx) * (p.0 - mx)).sum();
    let syy: f64 = points.iter().map(|p| (p.1 - my) * (p.1 - my)).sum();
    (sxx > 0.0 && syy > 0.0).then(|| sxy / (sxx * syy).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// By hand: x = [1, 2], y = [3, 4, 5]. U₁ = 0 (no x beats a y); U = 6. The 10 equally
    /// likely rank sets of x give U₁ = 0, 1, 2, 2, 3, 3, 4, 4, 5, 6, so P(U ≥ 6) = 1/10 and
    /// p = 0.2.
    #[test]
    fn a_small_case_by_hand() {
        let r = mann_whitney(&[1.0, 2.0], &[3.0, 4.0, 5.0]).unwrap();
        assert_eq!(r.u, 0.0);
        assert_eq!(r.method, Method::Exact);
        assert!((r.p - 0.2).abs() < 1e-15, "{}", r.p);
    }

    /// By hand, with ties: x = [1, 2, 2], y = [2, 3]. Ranks 1, 3, 3 | 3, 5: R₁ = 7, U₁ = 1,
    /// U = 5, mean 3. Ties: one group of 3, so s² = 6/12 · (6 − 24/20) = 2.4. With the
    /// continuity correction z = (5 − 3 − 0.5)/√2.4, and p = erfc(z/√2).
    #[test]
    fn a_tied_case_by_hand() {
        let r = mann_whitney(&[1.0, 2.0, 2.0], &[2.0, 3.0]).unwrap();
        assert_eq!(r.u, 1.0);
        assert_eq!(r.method, Method::Asymptotic);
        let z = 1.5 / 2.4f64.sqrt();
        let want = libm::erfc(z / std::f64::consts::SQRT_2);
        assert!((r.p - want).abs() < 1e-15, "{} vs {want}", r.p);
    }

    #[test]
    fn degenerate_samples() {
        assert!(mann_whitney(&[], &[1.0]).is_none());
        let r = mann_whitney(&[1.0, 1.0], &[1.0, 1.0]).unwrap();
        assert_eq!((r.u, r.p), (2.0, 1.0));
    }

    #[test]
    fn the_exact_distribution_sums_to_one() {
        for (m, n) in [(1, 1), (3, 5), (8, 8), (8, 40)] {
            assert!((exact_sf(0.0, m, n) - 1.0).abs() < 1e-12);
            assert!((exact_sf((m * n) as f64, m, n) * binomial(m + n, m) - 1.0).abs() < 1e-6);
        }
    }

    fn binomial(n: usize, k: usize) -> f64 {
        (1..=k).fold(1.0, |acc, i| acc * (n - k + i) as f64 / i as f64)
    }

    #[test]
    fn the_kde_integrates_to_one_and_uses_scipys_bandwidth() {
        let v = [1.0, 2.0, 2.5, 4.0, 7.0];
        let f = kde(&v, 0.2).unwrap();
        let (lo, hi, n) = (-10.0, 20.0, 30_000);
        let dx = (hi - lo) / n as f64;
        let area: f64 = (0..n).map(|k| f(lo + (k as f64 + 0.5) * dx) * dx).sum();
        assert!((area - 1.0).abs() < 1e-9, "{area}");
        // scipy's definition: a kernel sd of 0.2 × the sample sd (ddof 1, here 2.3345…).
        let h = 0.2 * 2.334_523_505_985_750_5;
        let want: f64 = v
            .iter()
            .map(|x: &f64| (-0.5 * ((2.0 - x) / h).powi(2)).exp())
            .sum::<f64>()
            / (5.0 * h * (2.0 * std::f64::consts::PI).sqrt());
        assert!((f(2.0) - want).abs() < 1e-12);
        assert!(kde(&[3.0, 3.0], 0.2).is_none());
    }

    #[test]
    fn pearson_is_one_on_a_line_and_undefined_without_spread() {
        let line = [(1.0, 2.0), (2.0, 4.0), (3.0, 6.0)];
        assert!((pearson(&line).unwrap() - 1.0).abs() < 1e-12);
        assert!(pearson(&[(1.0, 2.0), (1.0, 3.0)]).is_none());
    }

    #[test]
    fn percentiles_interpolate_as_numpy() {
        // numpy.percentile([1, 2, 3, 4], [25, 50, 75]) == [1.75, 2.5, 3.25]
        let v = [4.0, 1.0, 3.0, 2.0];
        assert_eq!(
            [25.0, 50.0, 75.0].map(|q| percentile(&v, q)),
            [1.75, 2.5, 3.25]
        );
        assert_eq!(percentile(&[7.0], 75.0), 7.0);
    }
}
