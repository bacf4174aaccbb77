// Scratch diagnostic (not committed): dense value iteration for pivoting at fixed theta_des.
use std::collections::BTreeMap;
use worker::held::Held;
use worker::system::System;

struct G {
    lo: [f64; 3],
    hi: [f64; 3],
    n: [usize; 3],
}
impl G {
    fn node(&self, d: usize, i: usize) -> f64 {
        self.lo[d] + (self.hi[d] - self.lo[d]) * i as f64 / (self.n[d] - 1) as f64
    }
    fn interp(&self, v: &[f64], s: &[f64]) -> f64 {
        let mut idx = [0usize; 3];
        let mut w = [0.0; 3];
        for d in 0..3 {
            let t = ((s[d] - self.lo[d]) / (self.hi[d] - self.lo[d]) * (self.n[d] - 1) as f64)
                .clamp(0.0, (self.n[d] - 1) as f64);
            let i = (t.floor() as usize).min(self.n[d] - 2);
            idx[d] = i;
            w[d] = t - i as f64;
        }
        let mut acc = 0.0;
        for c in 0..8 {
            let mut wt = 1.0;
            let mut lin = 0;
            for d in 0..3 {
                let b = (c >> d) & 1;
                wt *= if b == 1 { w[d] } else { 1.0 - w[d] };
            }
            let (i0, i1, i2) = (idx[0] + (c & 1), idx[1] + ((c >> 1) & 1), idx[2] + ((c >> 2) & 1));
            lin += (i0 * self.n[1] + i1) * self.n[2] + i2;
            acc += wt * v[lin];
        }
        acc
    }
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let arg = |i: usize, d: &str| a.get(i).cloned().unwrap_or(d.to_string());
    let hold: usize = arg(1, "1").parse().unwrap();
    let k: Vec<usize> = arg(2, "5,9,2").split(',').map(|x| x.parse().unwrap()).collect();
    let updates: usize = arg(3, "100").parse().unwrap();
    let act_hold: usize = arg(4, "1").parse().unwrap();
    let ns: Vec<usize> = arg(5, "50,50,9").split(',').map(|x| x.parse().unwrap()).collect();
    let sys = worker::systems::build_system("pivoting", &BTreeMap::new()).unwrap();
    let held = Held::new(sys.as_ref(), hold);
    let ag = sys.action_grids();
    let cols: Vec<Vec<f64>> = ag
        .iter()
        .zip(&k)
        .map(|(g, &kk)| {
            let n = g.nodes();
            (0..kk)
                .map(|j| n[(j * (n.len() - 1) + (kk - 1) / 2) / (kk - 1)])
                .collect()
        })
        .collect();
    let mut table = vec![];
    for &x in &cols[0] {
        for &y in &cols[1] {
            for &z in &cols[2] {
                table.extend_from_slice(&[x, y, z]);
            }
        }
    }
    let na = table.len() / 3;
    let g = G {
        lo: [0.0, -std::f64::consts::PI, -0.02],
        hi: [std::f64::consts::FRAC_PI_2, std::f64::consts::PI, 0.02],
        n: [ns[0], ns[1], ns[2]],
    };
    let nst = g.n[0] * g.n[1] * g.n[2];
    let mut total = 0;
    let mut succ = 0;
    for &td in &[0.2, 0.5, 0.8, 1.1, 1.4, std::f64::consts::FRAC_PI_2] {
        let mut states = Vec::with_capacity(nst * na * 4);
        for i0 in 0..g.n[0] {
            for i1 in 0..g.n[1] {
                for i2 in 0..g.n[2] {
                    for _ in 0..na {
                        states.extend_from_slice(&[g.node(0, i0), g.node(1, i1), g.node(2, i2), td]);
                    }
                }
            }
        }
        let acts: Vec<f64> = (0..nst).flat_map(|_| table.iter().copied()).collect();
        let mut next = vec![0.0; states.len()];
        let mut rew = vec![0.0; nst * na];
        held.step(&states, &acts, &mut next, &mut rew);
        let gm = held.gamma();
        let mut v = vec![0.0; nst];
        for _ in 0..updates {
            let nv: Vec<f64> = (0..nst)
                .map(|p| {
                    (0..na)
                        .map(|j| {
                            let q = p * na + j;
                            rew[q] + gm * g.interp(&v, &next[q * 4..q * 4 + 3])
                        })
                        .fold(f64::NEG_INFINITY, f64::max)
                })
                .collect();
            v = nv;
        }
        // act: every inner step, argmax over table of act_hold-step Q
        let ah = Held::new(sys.as_ref(), act_hold);
        let mut rng = tt::rng::Rng::new(7);
        for _ep in 0..8 {
            let mut s = vec![0.0, 0.0, rng.range(-0.01, 0.01), td];
            let mut st = vec![0.0; na * 4];
            let mut nx = vec![0.0; na * 4];
            let mut rw = vec![0.0; na];
            for _t in 0..2000 {
                for j in 0..na {
                    st[j * 4..j * 4 + 4].copy_from_slice(&s);
                }
                ah.step(&st, &table, &mut nx, &mut rw);
                let ga = ah.gamma() * 1.0;
                let mut best = (f64::NEG_INFINITY, 0);
                for j in 0..na {
                    let q = rw[j] + ga * g.interp(&v, &nx[j * 4..j * 4 + 3]);
                    if q > best.0 {
                        best = (q, j);
                    }
                }
                let mut n1 = vec![0.0; 4];
                let mut r1 = vec![0.0];
                sys.step(&s, &table[best.1 * 3..best.1 * 3 + 3], &mut n1, &mut r1);
                s = n1;
            }
            total += 1;
            let ok = (s[0] - td).abs() <= 0.05;
            if ok {
                succ += 1;
            }
            print!("{:.3}/{:.3}{} ", s[0], td, if ok { "+" } else { "-" });
        }
        println!();
    }
    println!("hold {hold} table {k:?} ({na}) updates {updates} act_hold {act_hold}: {succ}/{total}");
}
