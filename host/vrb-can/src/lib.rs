//! vrb-can: joint drives on CAN. The frame layer ([`frame`], [`candump`]
//! logs) is apart from the transport ([`bus`]: SocketCAN, recording,
//! replay); CANopen services ([`canopen`]), the CiA 402 state machine
//! ([`cia402`]) and the process data mapping ([`pdo`]) are pure encoding;
//! the [`master`] boots drives and runs them in cyclic synchronous torque
//! mode; [`drive`] simulates drives where none is attached; [`dbc`] writes
//! the DBC that describes every frame; [`link`] is the arm link over it.

pub mod bench;
pub mod bus;
pub mod candump;
pub mod canopen;
pub mod cia402;
pub mod dbc;
pub mod drive;
pub mod frame;
pub mod link;
pub mod master;
pub mod pdo;
pub mod session;

pub use frame::{DecodeError, Frame};
