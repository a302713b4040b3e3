//! Real polynomials stored highest power first (MATLAB convention), e.g. `[1, 52, 1566.5]` is
//! `s² + 52 s + 1566.5`.

use nalgebra::{Complex, DMatrix};

/// Product of two polynomials.
pub fn mul(a: &[f64], b: &[f64]) -> Vec<f64> {
    if a.is_empty() || b.is_empty() {
        return Vec::new();
    }
    let mut out = vec![0.0; a.len() + b.len() - 1];
    for (i, x) in a.iter().enumerate() {
        for (j, y) in b.iter().enumerate() {
            out[i + j] += x * y;
        }
    }
    out
}

/// Sum of two polynomials, aligned at the constant term.
pub fn add(a: &[f64], b: &[f64]) -> Vec<f64> {
    let n = a.len().max(b.len());
    let mut out = vec![0.0; n];
    for (i, x) in a.iter().rev().enumerate() {
        out[n - 1 - i] += x;
    }
    for (i, x) in b.iter().rev().enumerate() {
        out[n - 1 - i] += x;
    }
    out
}

/// `a` scaled by `k`.
pub fn scale(a: &[f64], k: f64) -> Vec<f64> {
    a.iter().map(|x| x * k).collect()
}

/// Left-pad with zeros to length `n` (no-op if already longer).
pub fn pad(a: &[f64], n: usize) -> Vec<f64> {
    let mut out = vec![0.0; n.saturating_sub(a.len())];
    out.extend_from_slice(a);
    out
}

/// Drop leading (highest-power) zeros, keeping at least one coefficient.
pub fn trim(a: &[f64]) -> Vec<f64> {
    let first = a
        .iter()
        .position(|x| *x != 0.0)
        .unwrap_or(a.len().saturating_sub(1));
    a[first..].to_vec()
}

/// Evaluate at a real point (Horner).
pub fn eval(a: &[f64], x: f64) -> f64 {
    a.iter().fold(0.0, |acc, c| acc * x + c)
}

/// Monic polynomial with the given roots. Complex roots must come in conjugate pairs for the
/// result to be real; the imaginary residue is returned so callers can reject unpaired roots.
pub fn from_roots(roots: &[Complex<f64>]) -> (Vec<f64>, f64) {
    let mut c = vec![Complex::new(1.0, 0.0)];
    for r in roots {
        let mut next = vec![Complex::new(0.0, 0.0); c.len() + 1];
        for (i, ci) in c.iter().enumerate() {
            next[i] += ci;
            next[i + 1] -= ci * r;
        }
        c = next;
    }
    let residue = c.iter().map(|z| z.im.abs()).fold(0.0, f64::max);
    (c.iter().map(|z| z.re).collect(), residue)
}

/// Roots from the eigenvalues of the companion matrix. Leading zeros are ignored.
pub fn roots(a: &[f64]) -> Vec<Complex<f64>> {
    let a = trim(a);
    let n = a.len().saturating_sub(1);
    if n == 0 || a[0] == 0.0 {
        return Vec::new();
    }
    let mut m = DMatrix::<f64>::zeros(n, n);
    for j in 0..n {
        m[(0, j)] = -a[j + 1] / a[0];
    }
    for i in 1..n {
        m[(i, i - 1)] = 1.0;
    }
    let mut r: Vec<Complex<f64>> = m.complex_eigenvalues().iter().copied().collect();
    // Stable, readable order: by real part, then imaginary part.
    r.sort_by(|x, y| x.re.total_cmp(&y.re).then(x.im.total_cmp(&y.im)));
    r
}

/// Characteristic polynomial `det(zI - A)` by the Faddeev–LeVerrier recursion (exact for the
/// small orders used here).
pub fn char_poly(a: &DMatrix<f64>) -> Vec<f64> {
    let n = a.nrows();
    let mut coeffs = vec![1.0];
    let mut m = DMatrix::<f64>::zeros(n, n);
    let id = DMatrix::<f64>::identity(n, n);
    for k in 1..=n {
        m = a * &m + &id * coeffs[k - 1];
        let c = -(a * &m).trace() / k as f64;
        coeffs.push(c);
    }
    coeffs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn multiply_and_add() {
        assert_eq!(mul(&[1.0, 2.0], &[1.0, 3.0]), vec![1.0, 5.0, 6.0]);
        assert_eq!(add(&[1.0, 0.0, 0.0], &[2.0, 3.0]), vec![1.0, 2.0, 3.0]);
    }

    #[test]
    fn roots_of_known_quadratic() {
        // s² + 3s + 2 = (s+1)(s+2)
        let r = roots(&[1.0, 3.0, 2.0]);
        assert!((r[0].re + 2.0).abs() < 1e-12 && (r[1].re + 1.0).abs() < 1e-12);
    }

    #[test]
    fn from_roots_inverts_roots() {
        let p = [1.0, 1.65, 5.0, 6.5, 2.0];
        let (q, residue) = from_roots(&roots(&p));
        assert!(residue < 1e-9);
        for (x, y) in p.iter().zip(&q) {
            assert!((x - y).abs() < 1e-9, "{p:?} vs {q:?}");
        }
    }

    #[test]
    fn char_poly_of_companion_matrix() {
        let a = DMatrix::from_row_slice(2, 2, &[-52.0, -1566.5, 1.0, 0.0]);
        let c = char_poly(&a);
        assert!((c[1] - 52.0).abs() < 1e-12 && (c[2] - 1566.5).abs() < 1e-9);
    }
}
