//! The one-sided Wilcoxon signed-rank test (the paper's test for ratings).

use serde::Serialize;

#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Wilcoxon {
    /// Pairs with a non-zero difference (zeros are dropped, Wilcoxon's rule).
    pub n: usize,
    /// Sum of the ranks of the positive differences.
    pub w_plus: f64,
    pub z: f64,
    /// One-sided p-value for "the second sample is larger".
    pub p_value: f64,
}

/// Tests whether `after` tends to be larger than `before` (paired). Normal
/// approximation with the tie correction and a continuity correction — what
/// statistics packages use when ranks are tied, as integer ratings always are.
pub(crate) fn wilcoxon_greater(before: &[f64], after: &[f64]) -> Wilcoxon {
    let mut d: Vec<f64> = before
        .iter()
        .zip(after)
        .map(|(b, a)| a - b)
        .filter(|x| x.abs() > 1e-12)
        .collect();
    let n = d.len();
    if n == 0 {
        return Wilcoxon {
            n,
            w_plus: 0.0,
            z: 0.0,
            p_value: 1.0,
        };
    }
    d.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
    // Average ranks over ties of |d|.
    let mut ranks = vec![0.0; n];
    let mut tie_term = 0.0;
    let mut i = 0;
    while i < n {
        let mut j = i;
        while j + 1 < n && (d[j + 1].abs() - d[i].abs()).abs() < 1e-12 {
            j += 1;
        }
        let rank = (i + j + 2) as f64 / 2.0;
        for r in &mut ranks[i..=j] {
            *r = rank;
        }
        let t = (j - i + 1) as f64;
        tie_term += t * t * t - t;
        i = j + 1;
    }
    let w_plus: f64 = d
        .iter()
        .zip(&ranks)
        .filter(|(x, _)| **x > 0.0)
        .map(|(_, r)| r)
        .sum();
    let nf = n as f64;
    let mean = nf * (nf + 1.0) / 4.0;
    let var = nf * (nf + 1.0) * (2.0 * nf + 1.0) / 24.0 - tie_term / 48.0;
    if var <= 0.0 {
        return Wilcoxon {
            n,
            w_plus,
            z: 0.0,
            p_value: if w_plus > mean { 0.0 } else { 1.0 },
        };
    }
    let z = (w_plus - mean - 0.5) / var.sqrt();
    Wilcoxon {
        n,
        w_plus,
        z,
        p_value: 1.0 - normal_cdf(z),
    }
}

/// Φ(x), via the complementary error function (Numerical Recipes' erfc,
/// fractional error < 1.2e-7).
pub(crate) fn normal_cdf(x: f64) -> f64 {
    0.5 * erfc(-x / std::f64::consts::SQRT_2)
}

fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 { r } else { 2.0 - r }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_normal_cdf_matches_tables() {
        assert!((normal_cdf(0.0) - 0.5).abs() < 1e-7);
        assert!((normal_cdf(1.96) - 0.975).abs() < 1e-4);
        assert!((normal_cdf(-1.645) - 0.05).abs() < 1e-4);
    }

    #[test]
    fn a_clear_improvement_is_significant_and_none_is_not() {
        let before = [2.0, 3.0, 2.0, 1.0, 3.0, 2.0, 2.0, 3.0, 1.0, 2.0, 3.0, 2.0];
        let after = [4.0, 5.0, 4.0, 3.0, 4.0, 5.0, 3.0, 5.0, 4.0, 4.0, 4.0, 3.0];
        let w = wilcoxon_greater(&before, &after);
        assert_eq!(w.n, 12);
        assert_eq!(w.w_plus, 78.0); // every difference positive: 1 + 2 + ... + 12
        // scipy (approx, correction=True): p = 0.0010522.
        assert!((w.p_value - 0.001_052_2).abs() < 1e-6, "{w:?}");
        let same = wilcoxon_greater(&before, &before);
        assert_eq!(same.p_value, 1.0);
        // Worse, not better: the one-sided p is large.
        assert!(wilcoxon_greater(&after, &before).p_value > 0.99);
    }

    #[test]
    fn matches_scipy_on_a_small_tied_sample() {
        // scipy 1.x: wilcoxon(after - before, alternative="greater",
        //   correction=True, method="approx", zero_method="wilcox")
        // -> statistic 19.5, p = 0.032994 (differences 1,0,2,-1,2,2,0,2; n = 6).
        let before = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0];
        let after = [2.0, 2.0, 5.0, 3.0, 7.0, 8.0, 7.0, 10.0];
        let w = wilcoxon_greater(&before, &after);
        assert_eq!(w.n, 6);
        assert_eq!(w.w_plus, 19.5);
        assert!((w.p_value - 0.032_994).abs() < 1e-4, "{w:?}");
    }
}
