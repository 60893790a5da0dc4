//! Damped-least-squares inverse kinematics on the core's chain, and the
//! choice among solutions from several starting postures.

use nalgebra::{DMatrix, DVector, Isometry3, Vector6};
use vrb_core::control::orientation_error;
use vrb_core::kin::{Chain, JointKind, JointVec, MAX_JOINTS, Pose};

/// Weight of orientation against position in IK (metres per radian).
const IK_ORIENTATION_WEIGHT: f64 = 0.3;
/// IK damping.
const IK_LAMBDA: f64 = 0.05;
/// IK iterations at most.
const IK_ITERATIONS: usize = 300;

/// The IK solution for `pose` from `starts`: the chosen orientation where
/// it can be had, position only where not (the paper lets the orientation
/// go rather than miss the point; the controller then gets the orientation
/// the solution has). The solution continued from `reference` (the step
/// before) wins when it reaches; otherwise, of the solutions within `tol`,
/// the one farthest from its joint limits (relative to each range: the
/// compliant arm wanders a little around any solution, and a limit trips
/// the controller's fault), less [`JUMP_WEIGHT`] per radian away from
/// `reference`. Returns the solution and its position residual.
pub(crate) fn best_ik(
    chain: &Chain,
    pose: &Isometry3<f64>,
    starts: &[&Vec<f64>],
    reference: Option<&Vec<f64>>,
    tol: f64,
) -> (Vec<f64>, f64) {
    // Continuing from the step before wins when it reaches at all.
    if let Some(q0) = reference {
        for w in [IK_ORIENTATION_WEIGHT, 0.0] {
            let (qs, r) = ik(chain, pose, q0, w);
            if r <= tol {
                return (qs, r);
            }
        }
    }
    let (mut q, mut residual) = (starts[0].clone(), f64::INFINITY);
    let mut best = f64::NEG_INFINITY;
    for w in [IK_ORIENTATION_WEIGHT, 0.0] {
        for s in starts {
            let (qs, r) = ik(chain, pose, s, w);
            let jump = reference.map_or(0.0, |q0| {
                qs.iter()
                    .zip(q0)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max)
            });
            let m = relative_margin(chain, &qs) - JUMP_WEIGHT * jump;
            let better = match (r <= tol, residual <= tol) {
                (true, true) => m > best,
                (true, false) => true,
                (false, true) => false,
                (false, false) => r < residual,
            };
            if better {
                (q, residual, best) = (qs, r, m);
            }
        }
        if residual <= tol {
            break;
        }
    }
    (q, residual)
}

/// Relative joint margin a radian (or metre) of jump from the previous
/// step's solution is worth when choosing among IK solutions.
const JUMP_WEIGHT: f64 = 0.05;

/// The smallest distance of any joint to its nearer limit, as a fraction of its range.
fn relative_margin(chain: &Chain, q: &[f64]) -> f64 {
    chain
        .limits()
        .iter()
        .zip(q)
        .map(|(l, v)| {
            let (lo, hi) = (l.lower as f64, l.upper as f64);
            if hi - lo > 1e-9 && hi.is_finite() && lo.is_finite() {
                (v - lo).min(hi - v) / (hi - lo)
            } else {
                0.5
            }
        })
        .fold(f64::INFINITY, f64::min)
}

/// How far inside a joint's limits IK stays (rad or m).
pub(crate) fn limit_margin(kind: JointKind) -> f64 {
    match kind {
        JointKind::Revolute => 0.08,
        JointKind::Prismatic => 0.005,
    }
}

/// Damped-least-squares IK toward `target` from `q0`, joints clamped to
/// their limits, orientation weighted by `w_orient` metres per radian (0:
/// position only); returns the solution and its remaining position error.
pub fn ik(chain: &Chain, target: &Isometry3<f64>, q0: &[f64], w_orient: f64) -> (Vec<f64>, f64) {
    let n = chain.dof();
    let mut q: Vec<f64> = q0.to_vec();
    let lim = chain.limits();
    let target32: Pose = target.cast::<f32>();
    let mut best = (q.clone(), f64::INFINITY);
    for _ in 0..IK_ITERATIONS {
        let k = chain.fk(&jv(&q));
        let p = k.tool.translation.vector.cast::<f64>();
        let ep = target.translation.vector - p;
        let eo = orientation_error(&target32.rotation, &k.tool.rotation).cast::<f64>();
        let res = ep.norm();
        if res < best.1 {
            best = (q.clone(), res);
        }
        if res < 1e-4 && (w_orient == 0.0 || eo.norm() < 1e-3) {
            break;
        }
        let j = chain.jacobian(&k);
        let e = Vector6::new(
            ep.x,
            ep.y,
            ep.z,
            w_orient * eo.x,
            w_orient * eo.y,
            w_orient * eo.z,
        );
        let mut jm = DMatrix::<f64>::zeros(6, n);
        for c in 0..n {
            for r in 0..6 {
                let w = if r < 3 { 1.0 } else { w_orient };
                jm[(r, c)] = j[(r, c)] as f64 * w;
            }
        }
        let jjt = &jm * jm.transpose() + DMatrix::<f64>::identity(6, 6) * IK_LAMBDA.powi(2);
        let Some(inv) = jjt.try_inverse() else { break };
        let dq: DVector<f64> = jm.transpose() * inv * DVector::from_column_slice(e.as_slice());
        for i in 0..n {
            // Small steps keep DLS in its linear range.
            let step = dq[i].clamp(-0.2, 0.2);
            let m = limit_margin(chain.kinds()[i]);
            q[i] = (q[i] + step).clamp(lim[i].lower as f64 + m, lim[i].upper as f64 - m);
        }
    }
    best
}

/// A joint vector of the core from `q` (f64, at most [`MAX_JOINTS`]).
pub(crate) fn jv(q: &[f64]) -> JointVec {
    let mut v = JointVec::zeros();
    for (i, x) in q.iter().take(MAX_JOINTS).enumerate() {
        v[i] = *x as f32;
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Every position the Panda reaches at some posture inside its limits is
    /// found from the home posture and the seeds: a plan refused as
    /// unreachable is the geometry's verdict, not the solver's.
    #[test]
    fn ik_finds_every_position_of_a_reachable_posture() {
        let robot = crate::primitive::Robot::panda(vrb_core::kin::panda());
        let lim = robot.chain.limits();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let starts: Vec<&Vec<f64>> = std::iter::once(&robot.home).chain(&robot.seeds).collect();
        for _ in 0..150 {
            let q: Vec<f64> = (0..7)
                .map(|i| rng.random_range(lim[i].lower as f64 + 0.1..lim[i].upper as f64 - 0.1))
                .collect();
            let pose: Isometry3<f64> = robot.chain.fk(&jv(&q)).tool.cast::<f64>();
            let (_, r) = best_ik(&robot.chain, &pose, &starts, None, 0.01);
            assert!(r <= 0.01, "{q:?}: {r} m left");
        }
    }
}
