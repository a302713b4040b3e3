//! SISO pole placement (Ackermann's formula) for controllers and, by duality, observers.

use nalgebra::{Complex, DMatrix, DVector, RowDVector};

use crate::error::ControlError;
use crate::poly;

/// Real coefficients of `∏(λ − pᵢ)`, rejecting pole sets that are not closed under conjugation.
pub fn poly_from_poles(poles: &[Complex<f64>]) -> Result<Vec<f64>, ControlError> {
    let (c, residue) = poly::from_roots(poles);
    let scale = c.iter().map(|x| x.abs()).fold(1.0, f64::max);
    if residue > 1e-9 * scale {
        return Err(ControlError::OutOfRange {
            what: "poles",
            reason: "complex poles must come in conjugate pairs".into(),
        });
    }
    Ok(c)
}

/// Gain `K` such that `eig(A − B K)` are `poles`.
pub fn place(
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    poles: &[Complex<f64>],
) -> Result<RowDVector<f64>, ControlError> {
    let n = a.nrows();
    if poles.len() != n || a.ncols() != n || b.len() != n {
        return Err(ControlError::Dimension(format!(
            "{} poles for a system of order {n}",
            poles.len()
        )));
    }
    let desired = poly_from_poles(poles)?;
    // Controllability matrix [B, AB, …, A^{n-1}B].
    let mut wc = DMatrix::zeros(n, n);
    let mut col = b.clone();
    for j in 0..n {
        wc.set_column(j, &col);
        col = a * col;
    }
    let wc_inv = wc
        .clone()
        .try_inverse()
        .filter(|m| m.iter().all(|x| x.is_finite()))
        .ok_or_else(|| ControlError::Singular("controllability matrix is singular".into()))?;
    // φ(A) = Aⁿ + c1 Aⁿ⁻¹ + … + cn I (Horner).
    let mut phi = DMatrix::<f64>::identity(n, n);
    for c in &desired[1..] {
        phi = a * phi + DMatrix::<f64>::identity(n, n) * *c;
    }
    let mut en = RowDVector::zeros(n);
    en[n - 1] = 1.0;
    Ok(en * wc_inv * phi)
}

/// Observer gain `L` such that `eig(A − L C)` are `poles` (duality with [`place`]).
pub fn place_observer(
    a: &DMatrix<f64>,
    c: &RowDVector<f64>,
    poles: &[Complex<f64>],
) -> Result<DVector<f64>, ControlError> {
    let k = place(&a.transpose(), &c.transpose(), poles)?;
    Ok(k.transpose())
}

/// Eigenvalues sorted by real then imaginary part (for reporting and comparison).
pub fn eigenvalues(a: &DMatrix<f64>) -> Vec<Complex<f64>> {
    let mut r: Vec<Complex<f64>> = a.complex_eigenvalues().iter().copied().collect();
    r.sort_by(|x, y| x.re.total_cmp(&y.re).then(x.im.total_cmp(&y.im)));
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &[Complex<f64>], b: &[Complex<f64>], tol: f64) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).norm() < tol)
    }

    #[test]
    fn places_double_integrator_poles() {
        // ẍ = u: K = [ωn² , 2ζωn] for states (x, ẋ) — here the analytic gains for poles −1, −2.
        let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let b = DVector::from_column_slice(&[0.0, 1.0]);
        let poles = [Complex::new(-1.0, 0.0), Complex::new(-2.0, 0.0)];
        let k = place(&a, &b, &poles).expect("controllable");
        assert!((k[0] - 2.0).abs() < 1e-12 && (k[1] - 3.0).abs() < 1e-12);
        let eig = eigenvalues(&(a - b * k));
        assert!(close(
            &eig,
            &[Complex::new(-2.0, 0.0), Complex::new(-1.0, 0.0)],
            1e-9
        ));
    }

    #[test]
    fn observer_by_duality() {
        let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -2.0, -3.0]);
        let c = RowDVector::from_row_slice(&[1.0, 0.0]);
        let poles = [Complex::new(-5.0, 1.0), Complex::new(-5.0, -1.0)];
        let l = place_observer(&a, &c, &poles).expect("observable");
        let eig = eigenvalues(&(&a - &l * &c));
        assert!(close(
            &eig,
            &[Complex::new(-5.0, -1.0), Complex::new(-5.0, 1.0)],
            1e-9
        ));
    }

    #[test]
    fn rejects_unpaired_complex_pole_and_uncontrollable_system() {
        let a = DMatrix::from_row_slice(2, 2, &[-1.0, 0.0, 0.0, -2.0]);
        let b = DVector::from_column_slice(&[1.0, 0.0]);
        let p = [Complex::new(-1.0, 1.0), Complex::new(-3.0, 0.0)];
        assert!(place(&a, &b, &p).is_err());
        let p = [Complex::new(-1.0, 0.0), Complex::new(-3.0, 0.0)];
        assert!(matches!(place(&a, &b, &p), Err(ControlError::Singular(_))));
    }
}
