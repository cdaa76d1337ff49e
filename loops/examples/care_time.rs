//! Times one CARE and one DARE of a random system: order n (first argument), inputs m =
//! max(2, n / 10), the LCG of the criterion bench.
use flightloop_loops::design::linalg::{eig, lcg_matrix, lyap, spectral_radius};
use flightloop_loops::design::riccati::{care, check_detectable, check_stabilisable, dare};
use nalgebra::DMatrix;
fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(100);
    let m = (n / 10).max(2);
    let mut seed = 5u64;
    let a = lcg_matrix(&mut seed, n, n);
    let b = lcg_matrix(&mut seed, n, m);
    let (q, r) = (DMatrix::identity(n, n), DMatrix::identity(m, m));
    let k = 20;
    let t = std::time::Instant::now();
    for _ in 0..k {
        check_stabilisable(&a, &b, "B", true).unwrap();
    }
    println!("pbh stab {:?}", t.elapsed() / k);
    let t = std::time::Instant::now();
    for _ in 0..k {
        check_detectable(&a, &q, "Q", true).unwrap();
    }
    println!("pbh det {:?}", t.elapsed() / k);
    let t = std::time::Instant::now();
    for _ in 0..k {
        eig(&a).unwrap();
    }
    println!("eig {:?}", t.elapsed() / k);
    let s = &a - DMatrix::identity(n, n) * 20.0;
    let t = std::time::Instant::now();
    for _ in 0..k {
        lyap(&s, &q).unwrap();
    }
    println!("lyap {:?}", t.elapsed() / k);
    let t = std::time::Instant::now();
    let x = care(&a, &b, &q, &r).unwrap();
    println!(
        "care n={n} m={m}: {:?}, residual {:.2e}, iterations {:?}",
        t.elapsed(),
        x.residual,
        x.iterations
    );
    let ad = &a * (0.9 / spectral_radius(&a).unwrap());
    let t = std::time::Instant::now();
    let x = dare(&ad, &b, &q, &r).unwrap();
    println!(
        "dare n={n}: {:?}, residual {:.2e}, iterations {:?}",
        t.elapsed(),
        x.residual,
        x.iterations
    );
}
