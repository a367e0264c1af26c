//! One decision of the actor-critic (policy and value networks of every agent, no autograd) by
//! hand against the tensor operations, alternating in one process, on the 5x5 grid's spec at
//! the plugins' default sizes: `cargo run --release -p rl-common --example act_speed`.
use plugin_api::testing::{grid_spec, varied_observation};
use rl_common::actor_critic::{ActorCritic, StepInputs};
use rl_common::nn::{LstmState, NetSizes};
use std::time::Instant;

fn main() -> Result<(), plugin_api::PluginError> {
    tch::set_num_threads(1);
    let spec = grid_spec(5, 5);
    let ppo = NetSizes { fc_wave: 128, fc_fp: 0, fc_wait: 32, lstm: 64 };
    let ma2c = NetSizes { fc_wave: 128, fc_fp: 64, fc_wait: 32, lstm: 64 };
    for (name, sizes, fp) in [("ia2c/ppo", ppo, false), ("ma2c", ma2c, true)] {
        let m = ActorCritic::new(&spec, sizes, 1.0, fp, 1, tch::Device::Cpu)?;
        for envs in [1usize, 4] {
            let xs: Vec<StepInputs> = (0..envs as u64).map(|e| m.inputs(&varied_observation(&spec, e + 1))).collect();
            let refs: Vec<&StepInputs> = xs.iter().collect();
            let fresh = || (0..envs).map(|_| m.fresh_runtime()).collect::<Vec<_>>();
            let (mut hand, mut tensors) = (Vec::new(), Vec::new());
            for _ in 0..5 {
                for (by_hand, out) in [(true, &mut hand), (false, &mut tensors)] {
                    let mut rts = fresh();
                    let t = Instant::now();
                    for _ in 0..120 {
                        let states: Vec<(&LstmState, &LstmState)> =
                            rts.iter().map(|r| (&r.state_pi, &r.state_v)).collect();
                        let outs = if by_hand {
                            m.decide_by_hand(&refs, &states)
                        } else {
                            Some(m.decide_by_tensors(&refs, &states))
                        };
                        for (rt, (_, p, v)) in rts.iter_mut().zip(outs.expect("CPU weights")) {
                            rt.state_pi = p;
                            rt.state_v = v;
                        }
                    }
                    out.push(t.elapsed().as_secs_f64() / 120.0 * 1e6);
                }
            }
            let median = |v: &mut Vec<f64>| {
                v.sort_by(f64::total_cmp);
                v[v.len() / 2]
            };
            let (h, t) = (median(&mut hand), median(&mut tensors));
            println!("{name}, {envs} env(s): per decision by hand {h:.0} us, by tensors {t:.0} us ({:.2} x)", h / t);
        }
    }
    Ok(())
}
