//! The CiA 402 (IEC 61800-7-201) drive state machine: states decoded from
//! the statusword, device-control commands decoded from the controlword,
//! the standard's transitions 0-16 (what a drive does: [`transition`]), and
//! the controlword a master sends to walk a drive toward a state
//! ([`controlword_toward`]).

/// Drive states (power drive system states).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum State {
    /// Initialising; no communication of the state machine yet.
    NotReadyToSwitchOn,
    /// Initialised; high voltage may be applied.
    SwitchOnDisabled,
    /// Voltage enabled, power stage off.
    ReadyToSwitchOn,
    /// Power stage on, no torque.
    SwitchedOn,
    /// Torque follows the command.
    OperationEnabled,
    /// Quick stop running (the drive brakes by its quick-stop option).
    QuickStopActive,
    /// A fault occurred; the drive runs its fault reaction.
    FaultReactionActive,
    /// Faulted; power stage off until a fault reset.
    Fault,
}

/// Statusword bits.
pub mod sw {
    /// Ready to switch on.
    pub const READY: u16 = 1 << 0;
    /// Switched on.
    pub const SWITCHED_ON: u16 = 1 << 1;
    /// Operation enabled.
    pub const ENABLED: u16 = 1 << 2;
    /// Fault.
    pub const FAULT: u16 = 1 << 3;
    /// Voltage enabled.
    pub const VOLTAGE: u16 = 1 << 4;
    /// Quick stop (active low: 0 = quick stop running).
    pub const QUICK_STOP: u16 = 1 << 5;
    /// Switch on disabled.
    pub const DISABLED: u16 = 1 << 6;
    /// Warning.
    pub const WARNING: u16 = 1 << 7;
    /// Remote: the controlword is obeyed.
    pub const REMOTE: u16 = 1 << 9;
    /// Cyclic modes: the drive follows the target value (bit 12).
    pub const FOLLOWING: u16 = 1 << 12;
}

impl State {
    /// Decodes a statusword by the standard's masks.
    pub fn from_statusword(w: u16) -> Self {
        match (w & 0x4f, w & 0x6f) {
            (0x00, _) => Self::NotReadyToSwitchOn,
            (0x40, _) => Self::SwitchOnDisabled,
            (_, 0x21) => Self::ReadyToSwitchOn,
            (_, 0x23) => Self::SwitchedOn,
            (_, 0x27) => Self::OperationEnabled,
            (_, 0x07) => Self::QuickStopActive,
            (0x0f, _) => Self::FaultReactionActive,
            (0x08, _) => Self::Fault,
            // Bit patterns the standard leaves undefined: treat as a fault.
            _ => Self::Fault,
        }
    }

    /// The state bits of a statusword for this state (bits 0-3, 5, 6).
    pub fn statusword_bits(self) -> u16 {
        match self {
            Self::NotReadyToSwitchOn => 0x00,
            Self::SwitchOnDisabled => 0x40,
            Self::ReadyToSwitchOn => 0x21,
            Self::SwitchedOn => 0x23,
            Self::OperationEnabled => 0x27,
            Self::QuickStopActive => 0x07,
            Self::FaultReactionActive => 0x0f,
            Self::Fault => 0x08,
        }
    }

    /// Whether the power stage drives the motor in this state.
    pub fn powered(self) -> bool {
        matches!(
            self,
            Self::OperationEnabled | Self::QuickStopActive | Self::FaultReactionActive
        )
    }
}

/// Device-control commands (controlword bits 0-3 and 7).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Command {
    /// `0b0110`: transitions 2, 6, 8.
    Shutdown,
    /// `0b0111`: transition 3; from operation enabled it is "disable operation" (5).
    SwitchOn,
    /// `0b1111`: transitions 4 and 16 (and 3 + 4 from ready to switch on).
    EnableOperation,
    /// `0bxx0x`: transitions 7, 9, 10, 12.
    DisableVoltage,
    /// `0bx01x`: transitions 7, 10, 11.
    QuickStop,
    /// Bit 7 (on its rising edge): transition 15.
    FaultReset,
}

/// Controlword values of the commands.
pub mod cw {
    /// Shutdown.
    pub const SHUTDOWN: u16 = 0x0006;
    /// Switch on (also disable operation).
    pub const SWITCH_ON: u16 = 0x0007;
    /// Switch on and enable operation.
    pub const ENABLE_OPERATION: u16 = 0x000f;
    /// Disable voltage.
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    /// Quick stop.
    pub const QUICK_STOP: u16 = 0x0002;
    /// Fault reset (bit 7).
    pub const FAULT_RESET: u16 = 0x0080;
}

impl Command {
    /// Decodes a controlword; `previous` decides the fault-reset edge.
    pub fn from_controlword(w: u16, previous: u16) -> Self {
        if w & cw::FAULT_RESET != 0 && previous & cw::FAULT_RESET == 0 {
            return Self::FaultReset;
        }
        match w & 0x0f {
            x if x & 0b0010 == 0 => Self::DisableVoltage,
            x if x & 0b0110 == 0b0010 => Self::QuickStop,
            x if x & 0b0111 == 0b0110 => Self::Shutdown,
            0b0111 => Self::SwitchOn,
            0b1111 => Self::EnableOperation,
            // 0b1110 etc. are covered above; the rest is 0b0111 with bit 3 variants.
            _ => Self::SwitchOn,
        }
    }
}

/// What a drive does on `cmd` in `s` (the standard's transitions; a fault
/// is not a command: see [`State::FaultReactionActive`]). Commands that
/// name no transition from `s` leave it unchanged. `quick_stop_done` says
/// the quick-stop ramp has ended (transition 12 then happens on its own).
pub fn transition(s: State, cmd: Command, quick_stop_done: bool) -> State {
    use Command as C;
    use State as S;
    match (s, cmd) {
        (S::SwitchOnDisabled, C::Shutdown) => S::ReadyToSwitchOn, // 2
        (S::ReadyToSwitchOn, C::SwitchOn) => S::SwitchedOn,       // 3
        (S::ReadyToSwitchOn, C::EnableOperation) => S::OperationEnabled, // 3 + 4
        (S::SwitchedOn, C::EnableOperation) => S::OperationEnabled, // 4
        (S::OperationEnabled, C::SwitchOn) => S::SwitchedOn,      // 5
        (S::SwitchedOn, C::Shutdown) => S::ReadyToSwitchOn,       // 6
        (S::ReadyToSwitchOn, C::QuickStop | C::DisableVoltage) => S::SwitchOnDisabled, // 7
        (S::OperationEnabled, C::Shutdown) => S::ReadyToSwitchOn, // 8
        (S::OperationEnabled, C::DisableVoltage) => S::SwitchOnDisabled, // 9
        (S::SwitchedOn, C::DisableVoltage | C::QuickStop) => S::SwitchOnDisabled, // 10
        (S::OperationEnabled, C::QuickStop) => S::QuickStopActive, // 11
        (S::QuickStopActive, C::DisableVoltage) => S::SwitchOnDisabled, // 12
        (S::QuickStopActive, _) if quick_stop_done => S::SwitchOnDisabled, // 12 (option codes 1-3)
        (S::QuickStopActive, C::EnableOperation) => S::OperationEnabled, // 16
        (S::Fault, C::FaultReset) => S::SwitchOnDisabled,         // 15
        (s, _) => s,
    }
}

/// The controlword that moves a drive in `s` one step toward operation
/// enabled (`enable`) or toward switch-on disabled (`!enable`). A fault is
/// reset only when `reset_fault` is set, and with an edge: the caller
/// alternates `reset_fault` with a cleared word (`previous` decides).
pub fn controlword_toward(s: State, enable: bool, reset_fault: bool, previous: u16) -> u16 {
    use State as S;
    if !enable {
        return match s {
            S::OperationEnabled => cw::QUICK_STOP,
            _ => cw::DISABLE_VOLTAGE,
        };
    }
    match s {
        S::NotReadyToSwitchOn | S::FaultReactionActive => cw::DISABLE_VOLTAGE,
        S::SwitchOnDisabled => cw::SHUTDOWN,
        S::ReadyToSwitchOn => cw::SWITCH_ON,
        S::SwitchedOn | S::OperationEnabled => cw::ENABLE_OPERATION,
        // After a quick stop the master does not resume by itself: disable
        // voltage, and a new start walks the drive up again.
        S::QuickStopActive => cw::DISABLE_VOLTAGE,
        S::Fault if reset_fault && previous & cw::FAULT_RESET == 0 => cw::FAULT_RESET,
        S::Fault => cw::DISABLE_VOLTAGE,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use Command as C;
    use State as S;

    const ALL: [State; 8] = [
        S::NotReadyToSwitchOn,
        S::SwitchOnDisabled,
        S::ReadyToSwitchOn,
        S::SwitchedOn,
        S::OperationEnabled,
        S::QuickStopActive,
        S::FaultReactionActive,
        S::Fault,
    ];

    #[test]
    fn statuswords_decode_by_the_standard_masks() {
        for s in ALL {
            // Unrelated bits (voltage, warning, remote, manufacturer) do not matter.
            for extra in [0, sw::VOLTAGE, sw::WARNING | sw::REMOTE, 0xc000] {
                let extra = if matches!(
                    s,
                    S::NotReadyToSwitchOn | S::SwitchOnDisabled | S::FaultReactionActive | S::Fault
                ) {
                    extra & !sw::QUICK_STOP
                } else {
                    extra
                };
                assert_eq!(
                    State::from_statusword(s.statusword_bits() | extra),
                    s,
                    "{s:?} {extra:#x}"
                );
            }
        }
        // Examples from drive manuals: 0x0250 switch on disabled, 0x0237 enabled, 0x0218 fault.
        assert_eq!(State::from_statusword(0x0250), S::SwitchOnDisabled);
        assert_eq!(State::from_statusword(0x0237), S::OperationEnabled);
        assert_eq!(State::from_statusword(0x0218), S::Fault);
        assert_eq!(State::from_statusword(0x0217), S::QuickStopActive);
    }

    #[test]
    fn controlwords_decode_to_commands() {
        assert_eq!(Command::from_controlword(0x06, 0), C::Shutdown);
        assert_eq!(Command::from_controlword(0x07, 0), C::SwitchOn);
        assert_eq!(Command::from_controlword(0x0f, 0), C::EnableOperation);
        assert_eq!(Command::from_controlword(0x00, 0), C::DisableVoltage);
        assert_eq!(Command::from_controlword(0x0d, 0), C::DisableVoltage);
        assert_eq!(Command::from_controlword(0x02, 0), C::QuickStop);
        assert_eq!(Command::from_controlword(0x0b, 0), C::QuickStop);
        assert_eq!(Command::from_controlword(0x80, 0), C::FaultReset);
        // No edge, no reset.
        assert_eq!(Command::from_controlword(0x80, 0x80), C::DisableVoltage);
    }

    #[test]
    fn the_standards_transitions() {
        let table: [(State, Command, State, &str); 16] = [
            (S::SwitchOnDisabled, C::Shutdown, S::ReadyToSwitchOn, "2"),
            (S::ReadyToSwitchOn, C::SwitchOn, S::SwitchedOn, "3"),
            (S::SwitchedOn, C::EnableOperation, S::OperationEnabled, "4"),
            (S::OperationEnabled, C::SwitchOn, S::SwitchedOn, "5"),
            (S::SwitchedOn, C::Shutdown, S::ReadyToSwitchOn, "6"),
            (S::ReadyToSwitchOn, C::QuickStop, S::SwitchOnDisabled, "7"),
            (
                S::ReadyToSwitchOn,
                C::DisableVoltage,
                S::SwitchOnDisabled,
                "7",
            ),
            (S::OperationEnabled, C::Shutdown, S::ReadyToSwitchOn, "8"),
            (
                S::OperationEnabled,
                C::DisableVoltage,
                S::SwitchOnDisabled,
                "9",
            ),
            (S::SwitchedOn, C::DisableVoltage, S::SwitchOnDisabled, "10"),
            (S::SwitchedOn, C::QuickStop, S::SwitchOnDisabled, "10"),
            (S::OperationEnabled, C::QuickStop, S::QuickStopActive, "11"),
            (
                S::QuickStopActive,
                C::DisableVoltage,
                S::SwitchOnDisabled,
                "12",
            ),
            (
                S::QuickStopActive,
                C::EnableOperation,
                S::OperationEnabled,
                "16",
            ),
            (S::Fault, C::FaultReset, S::SwitchOnDisabled, "15"),
            (
                S::ReadyToSwitchOn,
                C::EnableOperation,
                S::OperationEnabled,
                "3+4",
            ),
        ];
        for (from, cmd, to, t) in table {
            assert_eq!(transition(from, cmd, false), to, "transition {t}");
        }
        // A fault stays until reset, whatever else is commanded.
        for c in [
            C::Shutdown,
            C::SwitchOn,
            C::EnableOperation,
            C::DisableVoltage,
            C::QuickStop,
        ] {
            assert_eq!(transition(S::Fault, c, false), S::Fault);
        }
        // Quick stop ends on its own when the ramp is done (12).
        assert_eq!(
            transition(S::QuickStopActive, C::QuickStop, true),
            S::SwitchOnDisabled
        );
        assert_eq!(
            transition(S::QuickStopActive, C::QuickStop, false),
            S::QuickStopActive
        );
    }

    #[test]
    fn the_master_walks_every_state_to_operation_enabled() {
        for start in ALL {
            let mut s = if start == S::FaultReactionActive {
                S::Fault
            } else {
                start
            };
            if s == S::NotReadyToSwitchOn {
                s = S::SwitchOnDisabled; // transition 1 is the drive's own
            }
            let mut prev = 0u16;
            for _ in 0..8 {
                let w = controlword_toward(s, true, true, prev);
                s = transition(s, Command::from_controlword(w, prev), false);
                prev = w;
            }
            // From a quick stop the master disables and walks up again.
            assert_eq!(s, S::OperationEnabled, "from {start:?}");
        }
        // Without a fault reset the fault stays.
        let w = controlword_toward(S::Fault, true, false, 0);
        assert_eq!(
            transition(S::Fault, Command::from_controlword(w, 0), false),
            S::Fault
        );
        // Disabling from operation enabled goes through a quick stop.
        let w = controlword_toward(S::OperationEnabled, false, false, 0);
        assert_eq!(
            transition(S::OperationEnabled, Command::from_controlword(w, 0), false),
            S::QuickStopActive
        );
    }
}
