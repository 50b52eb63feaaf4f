//! Top eigenpairs of the small (n × n, n ≤ a few dozen) symmetric Gram matrices of FCE, in
//! caller-owned buffers: cyclic Jacobi (every eigenpair, robust) and warm-started power iteration
//! (the top pair only, a few matrix-vector products when the top eigenvalue stands clear).

/// Cyclic Jacobi eigen-decomposition of the symmetric n × n `a` (row-major), in place: on return
/// the diagonal of `a` holds the eigenvalues and the columns of `v` the unit eigenvectors.
pub(crate) fn jacobi_eigen(a: &mut [f64], v: &mut [f64], n: usize) {
    v.iter_mut().for_each(|x| *x = 0.0);
    for i in 0..n {
        v[i * n + i] = 1.0;
    }
    for _sweep in 0..64 {
        let mut off = 0.0;
        let mut diag = 0.0;
        for p in 0..n {
            diag += a[p * n + p] * a[p * n + p];
            for q in p + 1..n {
                off += a[p * n + q] * a[p * n + q];
            }
        }
        if off <= 1e-30 * diag || off == 0.0 {
            return;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = a[p * n + q];
                if apq == 0.0 {
                    continue;
                }
                let theta = (a[q * n + q] - a[p * n + p]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                // A ← A J (columns p, q), then A ← Jᵀ A (rows p, q); V ← V J.
                for k in 0..n {
                    let (akp, akq) = (a[k * n + p], a[k * n + q]);
                    a[k * n + p] = c * akp - s * akq;
                    a[k * n + q] = s * akp + c * akq;
                }
                for k in 0..n {
                    let (apk, aqk) = (a[p * n + k], a[q * n + k]);
                    a[p * n + k] = c * apk - s * aqk;
                    a[q * n + k] = s * apk + c * aqk;
                }
                a[p * n + q] = 0.0;
                a[q * n + p] = 0.0;
                for k in 0..n {
                    let (vkp, vkq) = (v[k * n + p], v[k * n + q]);
                    v[k * n + p] = c * vkp - s * vkq;
                    v[k * n + q] = s * vkp + c * vkq;
                }
            }
        }
    }
}

/// Largest change of the unit iterate at which power iteration has converged.
const POWER_TOLERANCE: f64 = 1e-14;
/// Power iterations before falling back to Jacobi (a top eigenvalue that does not stand clear).
const POWER_MAX_ITERATIONS: usize = 60;

/// Scratch for [`top_eigenpair`], allocated once for matrices up to `max_n` × `max_n`.
#[derive(Debug, Clone)]
pub(crate) struct TopEigenScratch {
    product: Vec<f64>,
    matrix: Vec<f64>,
    vectors: Vec<f64>,
}

impl TopEigenScratch {
    pub(crate) fn new(max_n: usize) -> Self {
        Self {
            product: vec![0.0; max_n],
            matrix: vec![0.0; max_n * max_n],
            vectors: vec![0.0; max_n * max_n],
        }
    }
}

/// The largest eigenvalue of the symmetric n × n `g` (row-major, read only) and its unit
/// eigenvector, written into `u`, which on entry holds the starting guess (the last call's
/// answer, for a matrix that changed a little). Power iteration, falling back to Jacobi when it
/// has not converged within 60 products. `None` for a non-finite matrix.
///
/// The sign of `u` is the one power iteration lands on; callers orient it.
pub(crate) fn top_eigenpair(
    g: &[f64],
    n: usize,
    u: &mut [f64],
    scratch: &mut TopEigenScratch,
) -> Option<f64> {
    let (g, u) = (&g[..n * n], &mut u[..n]);
    if g.iter().any(|x| !x.is_finite()) {
        return None;
    }
    let norm = u.iter().map(|x| x * x).sum::<f64>().sqrt();
    if norm.is_finite() && norm > 0.0 {
        u.iter_mut().for_each(|x| *x /= norm);
    } else {
        u.iter_mut().for_each(|x| *x = 1.0 / (n as f64).sqrt());
    }
    let w = &mut scratch.product[..n];
    for _ in 0..POWER_MAX_ITERATIONS {
        for (i, wi) in w.iter_mut().enumerate() {
            *wi = g[i * n..(i + 1) * n]
                .iter()
                .zip(u.iter())
                .map(|(a, b)| a * b)
                .sum();
        }
        let lambda: f64 = w.iter().zip(u.iter()).map(|(a, b)| a * b).sum();
        let norm = w.iter().map(|x| x * x).sum::<f64>().sqrt();
        if !(norm > 0.0 && norm.is_finite()) || lambda <= 0.0 {
            break;
        }
        let mut change = 0.0f64;
        for (ui, wi) in u.iter_mut().zip(w.iter()) {
            let next = wi / norm;
            change = change.max((next - *ui).abs());
            *ui = next;
        }
        if change <= POWER_TOLERANCE {
            return Some(rayleigh(g, u, n));
        }
    }
    let (a, v) = (&mut scratch.matrix[..n * n], &mut scratch.vectors[..n * n]);
    a.copy_from_slice(g);
    jacobi_eigen(a, v, n);
    let (top, lambda) = (0..n)
        .map(|i| (i, a[i * n + i]))
        .max_by(|x, y| x.1.total_cmp(&y.1))?;
    for (i, ui) in u.iter_mut().enumerate() {
        *ui = v[i * n + top];
    }
    Some(lambda)
}

/// `uᵀ G u` for a unit `u`.
fn rayleigh(g: &[f64], u: &[f64], n: usize) -> f64 {
    (0..n)
        .map(|i| {
            u[i] * g[i * n..(i + 1) * n]
                .iter()
                .zip(u)
                .map(|(a, b)| a * b)
                .sum::<f64>()
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jacobi_diagonalises_a_known_matrix() {
        // [[2, 1], [1, 2]]: eigenvalues 1 and 3, top eigenvector (1, 1)/√2.
        let mut a = vec![2.0, 1.0, 1.0, 2.0];
        let mut v = vec![0.0; 4];
        jacobi_eigen(&mut a, &mut v, 2);
        let (top, other) = if a[0] > a[3] { (0, 3) } else { (3, 0) };
        assert!((a[top] - 3.0).abs() < 1e-14 && (a[other] - 1.0).abs() < 1e-14);
        let col = if top == 0 { 0 } else { 1 };
        assert!((v[col].abs() - 0.5f64.sqrt()).abs() < 1e-14);
        assert!((v[2 + col].abs() - 0.5f64.sqrt()).abs() < 1e-14);
    }

    #[test]
    fn power_iteration_finds_the_top_pair() {
        // [[2, 1], [1, 2]] from a poor start: λ = 3, u = (1, 1)/√2.
        let g = [2.0, 1.0, 1.0, 2.0];
        let mut u = [1.0, 0.0];
        let mut s = TopEigenScratch::new(2);
        let lambda = top_eigenpair(&g, 2, &mut u, &mut s).unwrap();
        assert!((lambda - 3.0).abs() < 1e-13, "{lambda}");
        assert!((u[0] - 0.5f64.sqrt()).abs() < 1e-13 && (u[1] - 0.5f64.sqrt()).abs() < 1e-13);
    }

    #[test]
    fn a_tie_still_gives_a_unit_eigenvector() {
        // The identity: every vector is an eigenvector, so the start is the answer.
        let g = [1.0, 0.0, 0.0, 1.0];
        let mut u = [0.0, 0.0];
        let mut s = TopEigenScratch::new(2);
        let lambda = top_eigenpair(&g, 2, &mut u, &mut s).unwrap();
        assert!((lambda - 1.0).abs() < 1e-15);
        assert!((u[0].hypot(u[1]) - 1.0).abs() < 1e-15);
        assert!(top_eigenpair(&[f64::NAN, 0.0, 0.0, 1.0], 2, &mut u, &mut s).is_none());
    }

    #[test]
    fn a_start_with_no_top_component_falls_back_to_jacobi() {
        // diag(1, −1) from (1, 1): the first product has Rayleigh quotient 0, where power
        // iteration stops; Jacobi answers λ = 1, u = ±(1, 0).
        let g = [1.0, 0.0, 0.0, -1.0];
        let mut u = [1.0, 1.0];
        let mut s = TopEigenScratch::new(2);
        let lambda = top_eigenpair(&g, 2, &mut u, &mut s).unwrap();
        assert_eq!(lambda, 1.0);
        assert_eq!((u[0].abs(), u[1]), (1.0, 0.0));
    }
}
