//! Ways a CAN frame travels, behind one trait: SocketCAN (a real vehicle bus
//! or `vcan0`), CAN over UDP on loopback (a simulator in another process, and
//! tests: these machines have no vcan), and an in-process bus.

use std::net::{SocketAddr, UdpSocket};
use std::str::FromStr;
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::time::Duration;

use socketcan::{EmbeddedFrame, Socket};
use thiserror::Error;

use super::CanFrame;

#[derive(Debug, Error)]
pub enum TransportError {
    #[error(
        "cannot open CAN interface '{iface}': {reason} (on a vehicle bring it up with `ip link set {iface} up type can bitrate 500000`; without CAN hardware use --sim or --can udp:HOST:PORT)"
    )]
    NoInterface { iface: String, reason: String },
    #[error("UDP link {addr}: {source}")]
    Udp {
        addr: String,
        #[source]
        source: std::io::Error,
    },
    #[error("malformed CAN-over-UDP datagram of {0} bytes")]
    Malformed(usize),
    #[error("the other end of the in-process bus is gone")]
    Disconnected,
    #[error("CAN I/O: {0}")]
    Io(String),
    #[error("link '{0}': expected socketcan:IFACE, udp:HOST:PORT or udp-listen:HOST:PORT")]
    Spec(String),
}

pub trait CanTransport: Send {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError>;
    /// Waits at most `timeout` for the next frame.
    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, TransportError>;
    fn describe(&self) -> String;
}

/// A link as given on the command line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkSpec {
    SocketCan(String),
    /// Send to a peer (the vehicle or simulator), from an ephemeral port.
    Udp(SocketAddr),
    /// Bind here and answer whoever sends (the simulated vehicle's side).
    UdpListen(SocketAddr),
}

impl FromStr for LinkSpec {
    type Err = TransportError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || TransportError::Spec(s.to_string());
        if let Some(iface) = s.strip_prefix("socketcan:") {
            return if iface.is_empty() {
                Err(bad())
            } else {
                Ok(LinkSpec::SocketCan(iface.to_string()))
            };
        }
        if let Some(addr) = s.strip_prefix("udp-listen:") {
            return addr.parse().map(LinkSpec::UdpListen).map_err(|_| bad());
        }
        if let Some(addr) = s.strip_prefix("udp:") {
            return addr.parse().map(LinkSpec::Udp).map_err(|_| bad());
        }
        Err(bad())
    }
}

pub fn open(spec: &LinkSpec) -> Result<Box<dyn CanTransport>, TransportError> {
    Ok(match spec {
        LinkSpec::SocketCan(iface) => Box::new(SocketCanLink::open(iface)?),
        LinkSpec::Udp(peer) => Box::new(UdpLink::connect(*peer)?),
        LinkSpec::UdpListen(addr) => Box::new(UdpLink::listen(*addr)?),
    })
}

/// A read that ended because nothing arrived in time.
fn is_timeout(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
    )
}

/// Our datagram: CAN ID as u32 big-endian (bit 31 = extended), DLC, data.
pub(crate) fn to_datagram(f: &CanFrame) -> Vec<u8> {
    let id = f.id | if f.extended { 1 << 31 } else { 0 };
    let mut out = id.to_be_bytes().to_vec();
    out.push(f.data.len() as u8);
    out.extend_from_slice(&f.data);
    out
}

pub(crate) fn from_datagram(b: &[u8]) -> Result<CanFrame, TransportError> {
    if b.len() < 5 {
        return Err(TransportError::Malformed(b.len()));
    }
    let raw = u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
    let dlc = b[4] as usize;
    if dlc > 8 || b.len() != 5 + dlc {
        return Err(TransportError::Malformed(b.len()));
    }
    Ok(CanFrame {
        id: raw & 0x1FFF_FFFF,
        extended: raw & (1 << 31) != 0,
        data: b[5..].to_vec(),
    })
}

pub struct UdpLink {
    socket: UdpSocket,
    peer: Option<SocketAddr>,
    label: String,
}

impl UdpLink {
    pub fn connect(peer: SocketAddr) -> Result<UdpLink, TransportError> {
        let local: SocketAddr = if peer.is_ipv4() {
            "0.0.0.0:0"
        } else {
            "[::]:0"
        }
        .parse()
        .map_err(|_| TransportError::Spec(peer.to_string()))?;
        let socket = UdpSocket::bind(local).map_err(|source| TransportError::Udp {
            addr: peer.to_string(),
            source,
        })?;
        Ok(UdpLink {
            socket,
            peer: Some(peer),
            label: format!("udp:{peer}"),
        })
    }

    pub fn listen(addr: SocketAddr) -> Result<UdpLink, TransportError> {
        let socket = UdpSocket::bind(addr).map_err(|source| TransportError::Udp {
            addr: addr.to_string(),
            source,
        })?;
        let label = format!("udp-listen:{}", socket.local_addr().map_or(addr, |a| a));
        Ok(UdpLink {
            socket,
            peer: None,
            label,
        })
    }

    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.socket.local_addr().ok()
    }
}

impl CanTransport for UdpLink {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        // A listener that has not heard from anyone yet has nowhere to send.
        let Some(peer) = self.peer else { return Ok(()) };
        self.socket
            .send_to(&to_datagram(frame), peer)
            .map(|_| ())
            .map_err(|source| TransportError::Udp {
                addr: peer.to_string(),
                source,
            })
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, TransportError> {
        let err = |source| TransportError::Udp {
            addr: self.label.clone(),
            source,
        };
        self.socket
            .set_read_timeout(Some(timeout.max(Duration::from_micros(100))))
            .map_err(err)?;
        let mut buf = [0u8; 64];
        match self.socket.recv_from(&mut buf) {
            Ok((n, from)) => {
                if self.peer.is_none() {
                    self.peer = Some(from);
                }
                from_datagram(&buf[..n]).map(Some)
            }
            Err(e) if is_timeout(&e) => Ok(None),
            // Linux reports an ICMP "port unreachable" from an earlier send here.
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => Ok(None),
            Err(e) => Err(TransportError::Udp {
                addr: self.label.clone(),
                source: e,
            }),
        }
    }

    fn describe(&self) -> String {
        self.label.clone()
    }
}

/// One end of an in-process bus: what one end sends, the other receives.
pub struct InProcessLink {
    tx: Sender<CanFrame>,
    rx: Receiver<CanFrame>,
}

pub fn in_process_pair() -> (InProcessLink, InProcessLink) {
    let (a_tx, b_rx) = mpsc::channel();
    let (b_tx, a_rx) = mpsc::channel();
    (
        InProcessLink { tx: a_tx, rx: a_rx },
        InProcessLink { tx: b_tx, rx: b_rx },
    )
}

impl CanTransport for InProcessLink {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        self.tx
            .send(frame.clone())
            .map_err(|_| TransportError::Disconnected)
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, TransportError> {
        match self.rx.recv_timeout(timeout) {
            Ok(f) => Ok(Some(f)),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(TransportError::Disconnected),
        }
    }

    fn describe(&self) -> String {
        "in-process".into()
    }
}

pub(crate) struct SocketCanLink {
    socket: socketcan::CanSocket,
    iface: String,
}

impl SocketCanLink {
    pub fn open(iface: &str) -> Result<SocketCanLink, TransportError> {
        let socket =
            socketcan::CanSocket::open(iface).map_err(|e| TransportError::NoInterface {
                iface: iface.to_string(),
                reason: e.to_string(),
            })?;
        Ok(SocketCanLink {
            socket,
            iface: iface.to_string(),
        })
    }
}

impl CanTransport for SocketCanLink {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        let id: socketcan::Id = if frame.extended {
            socketcan::ExtendedId::new(frame.id).map(Into::into)
        } else {
            u16::try_from(frame.id)
                .ok()
                .and_then(socketcan::StandardId::new)
                .map(Into::into)
        }
        .ok_or_else(|| TransportError::Io(format!("CAN ID 0x{:X} out of range", frame.id)))?;
        let f = socketcan::CanFrame::new(id, &frame.data).ok_or_else(|| {
            TransportError::Io(format!(
                "{} data bytes do not fit a CAN frame",
                frame.data.len()
            ))
        })?;
        self.socket
            .write_frame(&f)
            .map_err(|e| TransportError::Io(e.to_string()))
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, TransportError> {
        match self.socket.read_frame_timeout(timeout) {
            Ok(socketcan::CanFrame::Data(f)) => {
                let (id, extended) = match f.id() {
                    socketcan::Id::Standard(s) => (s.as_raw() as u32, false),
                    socketcan::Id::Extended(e) => (e.as_raw(), true),
                };
                Ok(Some(CanFrame {
                    id,
                    extended,
                    data: f.data().to_vec(),
                }))
            }
            Ok(_) => Ok(None),
            Err(e) if is_timeout(&e) => Ok(None),
            Err(e) => Err(TransportError::Io(e.to_string())),
        }
    }

    fn describe(&self) -> String {
        format!("socketcan:{}", self.iface)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame() -> CanFrame {
        CanFrame {
            id: 0x120,
            extended: false,
            data: vec![1, 2, 3, 4, 5, 6, 7, 8],
        }
    }

    #[test]
    fn parses_link_specs() {
        assert_eq!(
            "socketcan:can0".parse::<LinkSpec>().unwrap(),
            LinkSpec::SocketCan("can0".into())
        );
        assert_eq!(
            "udp:127.0.0.1:47000".parse::<LinkSpec>().unwrap(),
            LinkSpec::Udp("127.0.0.1:47000".parse().unwrap())
        );
        assert!(matches!(
            "udp-listen:127.0.0.1:0".parse::<LinkSpec>().unwrap(),
            LinkSpec::UdpListen(_)
        ));
        assert!("can0".parse::<LinkSpec>().is_err());
        assert!("udp:nowhere".parse::<LinkSpec>().is_err());
    }

    #[test]
    fn datagrams_round_trip_and_reject_garbage() {
        let x = CanFrame {
            id: 0x18DA_F110,
            extended: true,
            data: vec![9],
        };
        for f in [frame(), x] {
            assert_eq!(from_datagram(&to_datagram(&f)).unwrap(), f);
        }
        assert!(from_datagram(&[1, 2]).is_err());
        assert!(from_datagram(&[0, 0, 1, 0x20, 9, 0, 0, 0, 0, 0, 0, 0, 0, 0]).is_err());
        assert!(from_datagram(&[0, 0, 1, 0x20, 3, 1]).is_err());
    }

    #[test]
    fn in_process_bus_delivers_both_ways() {
        let (mut a, mut b) = in_process_pair();
        a.send(&frame()).unwrap();
        assert_eq!(b.recv(Duration::from_millis(10)).unwrap(), Some(frame()));
        assert_eq!(b.recv(Duration::from_millis(1)).unwrap(), None);
        b.send(&frame()).unwrap();
        assert_eq!(a.recv(Duration::from_millis(10)).unwrap(), Some(frame()));
        drop(a);
        assert!(matches!(
            b.recv(Duration::from_millis(1)),
            Err(TransportError::Disconnected)
        ));
    }

    #[test]
    fn udp_on_loopback_learns_its_peer() {
        let mut server = UdpLink::listen("127.0.0.1:0".parse().unwrap()).unwrap();
        let addr = server.local_addr().unwrap();
        let mut client = UdpLink::connect(addr).unwrap();
        client.send(&frame()).unwrap();
        assert_eq!(
            server.recv(Duration::from_millis(500)).unwrap(),
            Some(frame())
        );
        server.send(&frame()).unwrap();
        assert_eq!(
            client.recv(Duration::from_millis(500)).unwrap(),
            Some(frame())
        );
        assert_eq!(client.recv(Duration::from_millis(5)).unwrap(), None);
    }

    #[test]
    fn missing_can_interface_is_a_clear_error() {
        let e = SocketCanLink::open("dtnone0").err().unwrap().to_string();
        assert!(e.contains("dtnone0") && e.contains("--sim"), "{e}");
    }
}
