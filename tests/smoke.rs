mod common;
use nbf::kernels::{Precision, Rows, dense::*};
#[test]
fn smoke() {
    let ctx = common::ctx();
    println!("{:?}", ctx.caps());
    let mut rng = common::Rng::new(1);
    let (n, k, m) = (1003, 37, 200);
    let shape = DenseShape { k, m, act: Activation::None };
    let w = rng.vec(m * k, 0.5);
    let b = rng.vec(m, 0.5);
    let x = rng.vec(n * k, 1.0);
    let p = Precision::F32;
    let d = Dense::new(&ctx, shape, &w, &b, p).unwrap();
    let xr = Rows::upload(&ctx, "x", &x, n, k, p).unwrap();
    let yr = Rows::new(&ctx, "y", n, m, p).unwrap();
    let prof = d.run(&ctx, &xr, &yr).unwrap();
    println!("{prof}");
    let y = yr.read(&ctx).unwrap();
    let r = reference(&x, n, shape, &w, &b);
    let e = y.iter().zip(&r).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    println!("max err {e}");
    common::assert_clean(&ctx);
}
