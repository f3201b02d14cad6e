//! The training losses of METHOD.md §5 in their exact published form, in double
//! precision with analytic gradients: circle loss (PREDATOR / GeoTransformer,
//! METHOD-SOURCES.md §6) and UR&R's correspondence loss (§3.2). These are the reference
//! the model's in-graph versions are tested against, and they are usable on their own
//! (for example to score descriptors).
//!
//! Circle loss conventions, replicated on purpose: feature distances are
//! `sqrt(2 - 2 cos)` of unit descriptors; the weights `alpha` are detached (they do not
//! receive gradients); entries outside the positive (or negative) mask have weight 0 and
//! still add `exp(0) = 1` to their row's log-sum-exp; rows and columns count only when
//! they have at least one positive and one negative.

/// Circle-loss settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CircleConfig {
    /// Positive radius, metres (pairs closer are positives).
    pub r_pos_m: f64,
    /// Safe radius, metres (pairs farther are negatives).
    pub r_safe_m: f64,
    /// Positive margin `m+`.
    pub margin_pos: f64,
    /// Negative margin `m-`.
    pub margin_neg: f64,
    /// Positive optimum `Delta+`.
    pub optimal_pos: f64,
    /// Negative optimum `Delta-`.
    pub optimal_neg: f64,
    /// Log scale `gamma`.
    pub gamma: f64,
}

impl Default for CircleConfig {
    /// METHOD-SOURCES.md §6's recommendation for F2M: r_pos 0.0375 + 0.001 m, r_safe
    /// 0.1 m, margins and optima 0.1 / 1.4, gamma 24 (GeoTransformer).
    fn default() -> Self {
        CircleConfig {
            r_pos_m: 0.0385,
            r_safe_m: 0.1,
            margin_pos: 0.1,
            margin_neg: 1.4,
            optimal_pos: 0.1,
            optimal_neg: 1.4,
            gamma: 24.0,
        }
    }
}

/// A dense row-major matrix.
#[derive(Clone, Debug, PartialEq)]
pub struct Matrix {
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// `rows * cols` values.
    pub data: Vec<f64>,
}

impl Matrix {
    /// A matrix from a function of (row, column).
    pub fn from_fn(rows: usize, cols: usize, f: impl Fn(usize, usize) -> f64) -> Self {
        Matrix {
            rows,
            cols,
            data: (0..rows * cols).map(|k| f(k / cols, k % cols)).collect(),
        }
    }

    #[inline]
    fn at(&self, i: usize, j: usize) -> f64 {
        self.data[i * self.cols + j]
    }
}

fn softplus(x: f64) -> f64 {
    if x > 30.0 { x } else { x.exp().ln_1p() }
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// Log-sum-exp of `v` and the softmax weights (its gradient).
fn lse(v: &[f64]) -> (f64, Vec<f64>) {
    let m = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let e: Vec<f64> = v.iter().map(|x| (x - m).exp()).collect();
    let s: f64 = e.iter().sum();
    (m + s.ln(), e.into_iter().map(|x| x / s).collect())
}

/// The circle loss of a coordinate-distance matrix `d_xyz` (rows: source points,
/// columns: reference points) and a feature-distance matrix `d_feat` of the same shape,
/// with its gradient with respect to `d_feat` (weights detached). Returns `None` when no
/// row and no column has both a positive and a negative.
pub fn circle_loss(
    d_xyz: &Matrix,
    d_feat: &Matrix,
    config: &CircleConfig,
) -> Option<(f64, Matrix)> {
    assert_eq!(
        (d_xyz.rows, d_xyz.cols),
        (d_feat.rows, d_feat.cols),
        "matrix shapes differ"
    );
    let (n, m) = (d_xyz.rows, d_xyz.cols);
    let pos = |i: usize, j: usize| d_xyz.at(i, j) < config.r_pos_m;
    let neg = |i: usize, j: usize| d_xyz.at(i, j) > config.r_safe_m;
    // Detached weights: zero outside the masks.
    let w_pos = Matrix::from_fn(n, m, |i, j| {
        if pos(i, j) {
            (d_feat.at(i, j) - config.optimal_pos).max(0.0)
        } else {
            0.0
        }
    });
    let w_neg = Matrix::from_fn(n, m, |i, j| {
        if neg(i, j) {
            (config.optimal_neg - d_feat.at(i, j)).max(0.0)
        } else {
            0.0
        }
    });
    let g = config.gamma;
    let mut grad = Matrix::from_fn(n, m, |_, _| 0.0);
    // One side (rows when `by_rows`, else columns): the mean of softplus(LSE+ + LSE-) / gamma
    // over selected anchors, accumulating d(mean)/d(d_feat) into `grad` scaled by 1/2.
    let side = |by_rows: bool, grad: &mut Matrix| -> Option<f64> {
        let (anchors, others) = if by_rows { (n, m) } else { (m, n) };
        let idx = |a: usize, o: usize| if by_rows { (a, o) } else { (o, a) };
        let selected: Vec<usize> = (0..anchors)
            .filter(|&a| {
                (0..others).any(|o| {
                    let (i, j) = idx(a, o);
                    pos(i, j)
                }) && (0..others).any(|o| {
                    let (i, j) = idx(a, o);
                    neg(i, j)
                })
            })
            .collect();
        if selected.is_empty() {
            return None;
        }
        let mut total = 0.0;
        for &a in &selected {
            let lp: Vec<f64> = (0..others)
                .map(|o| {
                    let (i, j) = idx(a, o);
                    g * w_pos.at(i, j) * (d_feat.at(i, j) - config.margin_pos)
                })
                .collect();
            let ln: Vec<f64> = (0..others)
                .map(|o| {
                    let (i, j) = idx(a, o);
                    g * w_neg.at(i, j) * (config.margin_neg - d_feat.at(i, j))
                })
                .collect();
            let (sp, softmax_p) = lse(&lp);
            let (sn, softmax_n) = lse(&ln);
            total += softplus(sp + sn) / g;
            // d/d(d_feat): sigmoid(sp + sn) / g * (softmax_p * g w+ - softmax_n * g w-).
            let outer = sigmoid(sp + sn) / g / selected.len() as f64 * 0.5;
            for o in 0..others {
                let (i, j) = idx(a, o);
                grad.data[i * m + j] +=
                    outer * (softmax_p[o] * g * w_pos.at(i, j) - softmax_n[o] * g * w_neg.at(i, j));
            }
        }
        Some(total / selected.len() as f64)
    };
    let rows = side(true, &mut grad);
    let cols = side(false, &mut grad);
    match (rows, cols) {
        (None, None) => None,
        // With one side empty the published code still averages the two halves.
        (r, c) => Some((0.5 * (r.unwrap_or(0.0) + c.unwrap_or(0.0)), grad)),
    }
}

/// UR&R's correspondence loss: `sum_i (w_i / sum w) ||R x_i + t - y_i||` for the pose
/// `(r, t)` (row-major 3x3 and a translation), with its gradient with respect to the
/// weights. `None` when the weights sum to zero.
pub fn correspondence_loss(
    r: &[[f64; 3]; 3],
    t: &[f64; 3],
    src: &[[f64; 3]],
    reference: &[[f64; 3]],
    weights: &[f64],
) -> Option<(f64, Vec<f64>)> {
    let total: f64 = weights.iter().sum();
    if total <= 0.0 {
        return None;
    }
    let residual: Vec<f64> = src
        .iter()
        .zip(reference)
        .map(|(x, y)| {
            let p: [f64; 3] = std::array::from_fn(|k| {
                r[k][0] * x[0] + r[k][1] * x[1] + r[k][2] * x[2] + t[k] - y[k]
            });
            (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt()
        })
        .collect();
    let loss: f64 = weights
        .iter()
        .zip(&residual)
        .map(|(w, e)| w * e)
        .sum::<f64>()
        / total;
    // d/dw_k of sum w e / sum w = (e_k - loss) / sum w.
    let grad = residual.iter().map(|e| (e - loss) / total).collect();
    Some((loss, grad))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One anchor row with one positive (d_feat 0.5) and one negative (d_feat 0.6):
    /// w+ = 0.5 - 0.1 = 0.4, w- = 1.4 - 0.6 = 0.8;
    /// LSE+ = ln(exp(24 * 0.4 * (0.5 - 0.1)) + 1) (the negative's entry adds exp(0));
    /// LSE- = ln(1 + exp(24 * 0.8 * (1.4 - 0.6)));
    /// row loss = softplus(LSE+ + LSE-) / 24. The columns: column 0 has only the
    /// positive and column 1 only the negative, so no column is selected and the loss is
    /// half the row loss.
    #[test]
    fn circle_loss_matches_a_hand_computed_case() {
        let d_xyz = Matrix {
            rows: 1,
            cols: 2,
            data: vec![0.01, 0.5],
        };
        let d_feat = Matrix {
            rows: 1,
            cols: 2,
            data: vec![0.5, 0.6],
        };
        let cfg = CircleConfig::default();
        let (loss, _) = circle_loss(&d_xyz, &d_feat, &cfg).unwrap();
        let lp = ((24.0f64 * 0.4 * 0.4).exp() + 1.0).ln();
        let ln = (1.0 + (24.0f64 * 0.8 * 0.8).exp()).ln();
        let expected = 0.5 * softplus(lp + ln) / 24.0;
        assert!((loss - expected).abs() < 1e-12, "{loss} vs {expected}");
        // Nothing positive: no anchor, no loss.
        let far = Matrix {
            rows: 1,
            cols: 2,
            data: vec![0.5, 0.5],
        };
        assert!(circle_loss(&far, &d_feat, &cfg).is_none());
        // Perfect features (positives at distance <= 0.1, negatives >= 1.4) leave only
        // the constant count terms: loss = softplus(ln 2 + ln 2) / 24 / 2.
        let good = Matrix {
            rows: 1,
            cols: 2,
            data: vec![0.05, 1.6],
        };
        let (l, g) = circle_loss(&d_xyz, &good, &cfg).unwrap();
        assert!((l - 0.5 * softplus(2.0 * 2f64.ln()) / 24.0).abs() < 1e-12);
        assert!(
            g.data.iter().all(|x| x.abs() < 1e-15),
            "no gradient at the optimum"
        );
    }

    #[test]
    fn circle_loss_gradient_matches_finite_differences_with_frozen_weights() {
        // 4 x 5 case with several positives and negatives per row and column.
        let d_xyz = Matrix::from_fn(4, 5, |i, j| {
            if i == j {
                0.01
            } else if (i + j) % 3 == 0 {
                0.05
            } else {
                0.3 + 0.1 * (i + j) as f64
            }
        });
        let d_feat = Matrix::from_fn(4, 5, |i, j| 0.3 + 0.17 * ((3 * i + 5 * j) % 7) as f64);
        let cfg = CircleConfig {
            gamma: 4.0,
            ..CircleConfig::default()
        };
        let (_, grad) = circle_loss(&d_xyz, &d_feat, &cfg).unwrap();
        assert!(
            grad.data.iter().filter(|g| g.abs() > 1e-4).count() >= 5,
            "a case with real gradients"
        );
        // The weights are detached, so differentiate with them frozen at their values
        // for the unperturbed distances.
        let h = 1e-6;
        for k in 0..d_feat.data.len() {
            let eval = |delta: f64| {
                let mut d = d_feat.clone();
                d.data[k] += delta;
                circle_loss_frozen(&d_xyz, &d, &cfg, &d_feat)
            };
            let fd = (eval(h) - eval(-h)) / (2.0 * h);
            assert!(
                (fd - grad.data[k]).abs() < 1e-6,
                "entry {k}: analytic {} vs numeric {fd}",
                grad.data[k]
            );
        }
    }

    /// The circle loss with the weights computed from `alpha_from` (detached), used for
    /// the finite-difference check.
    fn circle_loss_frozen(
        d_xyz: &Matrix,
        d_feat: &Matrix,
        cfg: &CircleConfig,
        alpha_from: &Matrix,
    ) -> f64 {
        let (n, m) = (d_xyz.rows, d_xyz.cols);
        let g = cfg.gamma;
        let pos = |i: usize, j: usize| d_xyz.at(i, j) < cfg.r_pos_m;
        let neg = |i: usize, j: usize| d_xyz.at(i, j) > cfg.r_safe_m;
        let wp = |i: usize, j: usize| {
            if pos(i, j) {
                (alpha_from.at(i, j) - cfg.optimal_pos).max(0.0)
            } else {
                0.0
            }
        };
        let wn = |i: usize, j: usize| {
            if neg(i, j) {
                (cfg.optimal_neg - alpha_from.at(i, j)).max(0.0)
            } else {
                0.0
            }
        };
        let side = |by_rows: bool| {
            let (a_n, o_n) = if by_rows { (n, m) } else { (m, n) };
            let idx = |a: usize, o: usize| if by_rows { (a, o) } else { (o, a) };
            let sel: Vec<usize> = (0..a_n)
                .filter(|&a| {
                    (0..o_n).any(|o| {
                        let (i, j) = idx(a, o);
                        pos(i, j)
                    }) && (0..o_n).any(|o| {
                        let (i, j) = idx(a, o);
                        neg(i, j)
                    })
                })
                .collect();
            let total: f64 = sel
                .iter()
                .map(|&a| {
                    let lp: Vec<f64> = (0..o_n)
                        .map(|o| {
                            let (i, j) = idx(a, o);
                            g * wp(i, j) * (d_feat.at(i, j) - cfg.margin_pos)
                        })
                        .collect();
                    let ln: Vec<f64> = (0..o_n)
                        .map(|o| {
                            let (i, j) = idx(a, o);
                            g * wn(i, j) * (cfg.margin_neg - d_feat.at(i, j))
                        })
                        .collect();
                    softplus(lse(&lp).0 + lse(&ln).0) / g
                })
                .sum();
            if sel.is_empty() {
                0.0
            } else {
                total / sel.len() as f64
            }
        };
        0.5 * (side(true) + side(false))
    }

    #[test]
    fn correspondence_loss_is_the_weighted_mean_residual() {
        let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let src = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]];
        let reference = [[0.0, 0.0, 1.0], [1.0, 3.0, 4.0]];
        // Residuals 1 and 5 with weights 3 and 1: (3 * 1 + 1 * 5) / 4 = 2.
        let (l, g) = correspondence_loss(&id, &[0.0; 3], &src, &reference, &[3.0, 1.0]).unwrap();
        assert!((l - 2.0).abs() < 1e-12);
        // Gradient by finite differences.
        let h = 1e-7;
        for k in 0..2 {
            let mut w = [3.0, 1.0];
            w[k] += h;
            let (lh, _) = correspondence_loss(&id, &[0.0; 3], &src, &reference, &w).unwrap();
            assert!(((lh - l) / h - g[k]).abs() < 1e-5);
        }
        assert!(correspondence_loss(&id, &[0.0; 3], &src, &reference, &[0.0, 0.0]).is_none());
    }
}
