//! The firmware's message handling together with its controller, on the
//! host: whatever bytes or messages arrive, in any order, the control cycle
//! never panics and its torques stay finite and within the arm's limits.

use proptest::prelude::*;
use vrb_core::wire::{self, HoldMode, HostMsg, MAX_FRAME};
use vrb_firmware::app::{Control, ImageSlot, TxBuffer};

/// Finite values mostly, the troublesome ones sometimes.
fn value() -> impl Strategy<Value = f32> {
    prop_oneof![
        6 => -3.0f32..3.0,
        1 => -1e6f32..1e6,
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(0.0),
    ]
}

fn joints() -> impl Strategy<Value = [f32; 8]> {
    proptest::array::uniform8(value())
}

fn message() -> impl Strategy<Value = HostMsg> {
    prop_oneof![
        Just(HostMsg::Heartbeat),
        Just(HostMsg::Start),
        Just(HostMsg::Stop),
        Just(HostMsg::EStop),
        Just(HostMsg::ResetEStop),
        Just(HostMsg::Infer),
        Just(HostMsg::SetHoldMode(HoldMode::Joint)),
        Just(HostMsg::SetHoldMode(HoldMode::Cartesian)),
        (joints(), joints()).prop_map(|(k, d)| HostMsg::SetJointGains { k, d }),
        (value(), value(), value()).prop_map(|(translational, rotational, nullspace)| {
            HostMsg::SetCartesianGains {
                translational: translational.abs() * 100.0,
                rotational,
                nullspace,
            }
        }),
        (joints(), value()).prop_map(|(q, min_duration)| HostMsg::PushJoint { q, min_duration }),
        (
            proptest::array::uniform3(value()),
            proptest::array::uniform4(value()),
            value()
        )
            .prop_map(
                |(position, quaternion_wxyz, min_duration)| HostMsg::PushCartesian {
                    position,
                    quaternion_wxyz,
                    min_duration,
                }
            ),
        (value(), value()).prop_map(|(width, force)| HostMsg::Gripper { width, force }),
        (joints(), joints(), joints(), any::<u32>()).prop_map(|(q, dq, coriolis, stamp)| {
            HostMsg::ArmState {
                q,
                dq,
                coriolis,
                stamp,
            }
        }),
        any::<u16>().prop_map(|timeout_ms| HostMsg::SetWatchdog { timeout_ms }),
        any::<u16>().prop_map(|every_cycles| HostMsg::SetStateRate { every_cycles }),
        (any::<u32>(), proptest::collection::vec(any::<u8>(), 0..300)).prop_map(|(o, d)| {
            HostMsg::ImageChunk {
                offset: o % 40_000,
                data: heapless::Vec::from_slice(&d[..d.len().min(256)]).unwrap_or_default(),
            }
        }),
    ]
}

/// What arrives between two cycles: a whole message, or raw bytes (noise,
/// a cut frame).
#[derive(Debug, Clone)]
enum Input {
    Msg(Box<HostMsg>),
    Bytes(Vec<u8>),
}

fn input() -> impl Strategy<Value = Input> {
    prop_oneof![
        4 => message().prop_map(|m| Input::Msg(Box::new(m))),
        1 => proptest::collection::vec(any::<u8>(), 0..64).prop_map(Input::Bytes),
    ]
}

static IMAGE: ImageSlot = ImageSlot::new();

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]
    #[test]
    fn any_input_leaves_the_torques_finite_and_within_limits(
        seq in proptest::collection::vec((input(), 0u8..4), 1..80),
    ) {
        let mut c = Control::new();
        let mut tx = TxBuffer::new();
        let limits: Vec<f32> = c.ctrl.chain().limits().iter().map(|l| l.effort).collect();
        let mut frame = [0u8; MAX_FRAME];
        for (i, (inp, cycles)) in seq.iter().enumerate() {
            let bytes: Vec<u8> = match inp {
                Input::Msg(m) => {
                    let n = wire::encode(i as u16, m.as_ref(), &mut frame).unwrap_or(0);
                    frame[..n].to_vec()
                }
                Input::Bytes(b) => b.clone(),
            };
            c.poll(&mut bytes.as_slice(), &mut tx, &IMAGE, 96 * 96 * 3, usize::MAX);
            for _ in 0..*cycles {
                let out = c.cycle(&mut tx);
                for (j, &lim) in limits.iter().enumerate() {
                    prop_assert!(out.tau[j].is_finite(), "joint {j}: {}", out.tau[j]);
                    prop_assert!(out.tau[j].abs() <= lim, "joint {j}: {} > {lim}", out.tau[j]);
                }
                prop_assert!(out.tau.iter().skip(limits.len()).all(|&t| t == 0.0));
            }
            // Keep the buffer from filling (as the UART drains it).
            tx.drain(|_| true);
        }
    }
}
