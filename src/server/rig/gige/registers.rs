//! The link's own registers: the bootstrap block of the standard (its
//! strings, the XML's URL, the privilege and the stream channel), the XML
//! in device memory, and a feature value as its register's bytes.

use super::*;

/// The value of a feature as its register's bytes.
pub(super) fn encode_register(value: &Value<'_>, out: &mut [u8; 256]) -> usize {
    match value {
        Value::Integer(v) => out[..8].copy_from_slice(&v.to_be_bytes()),
        Value::Float(v) => out[..8].copy_from_slice(&v.to_be_bytes()),
        Value::Boolean(v) => out[..4].copy_from_slice(&u32::from(*v).to_be_bytes()),
        Value::Enumeration(v) => out[..4].copy_from_slice(&v.to_be_bytes()),
        Value::String(s) => {
            out.fill(0);
            let n = s.len().min(255);
            out[..n].copy_from_slice(&s.as_bytes()[..n]);
            return 256;
        }
    }
    match value {
        Value::Integer(_) | Value::Float(_) => 8,
        _ => 4,
    }
}

pub(super) fn discovery_ack(shared: &Shared, out: &mut [u8]) -> usize {
    let n = gvcp::DISCOVERY_ACK_LEN;
    let _ = read_memory(shared, 0, &mut out[..n]);
    // Discovery carries the spec version in 2 × 16 bits (same word).
    n
}

/// `s` then zeros, the last byte always 0 (a C string of the field's size).
fn put_bytes(out: &mut [u8], s: &[u8]) {
    out.fill(0);
    let n = s.len().min(out.len() - 1);
    out[..n].copy_from_slice(&s[..n]);
}

/// Reads bootstrap bytes, or the XML, into `out` (4-aligned).
pub(super) fn read_memory(shared: &Shared, address: u32, out: &mut [u8]) -> Result<(), Status> {
    let end = address as usize + out.len();
    let xml = regmap::XML_ADDRESS as usize;
    if address as usize >= xml {
        let off = address as usize - xml;
        // Past the end reads as zeros, up to the next 4-byte boundary.
        if off > shared.xml.len() + 4 {
            return Err(Status::InvalidAddress);
        }
        for (i, b) in out.iter_mut().enumerate() {
            *b = shared.xml.get(off + i).copied().unwrap_or(0);
        }
        return Ok(());
    }
    if end > regmap::FEATURE_BASE as usize {
        return Err(Status::InvalidAddress);
    }
    // String regions first (bytes, not words), borrowed: a READMEM (and
    // every discovery ack) allocates nothing. The user name is the bytes
    // the host wrote, up to its first 0.
    let id = &shared.identity;
    let user_name = shared.lock().user_name;
    let user_len = user_name.iter().position(|&b| b == 0).unwrap_or(user_name.len());
    let strings: [((u32, u32), &[u8]); 8] = [
        (regmap::MANUFACTURER_NAME, id.vendor.as_bytes()),
        (regmap::MODEL_NAME, id.model.as_bytes()),
        (regmap::DEVICE_VERSION, id.version.as_bytes()),
        (regmap::MANUFACTURER_INFO, b"Undique flash-ladar emulator"),
        (regmap::SERIAL_NUMBER, id.serial.as_bytes()),
        (regmap::USER_NAME, &user_name[..user_len]),
        (regmap::FIRST_URL, shared.xml_url.as_bytes()),
        (regmap::SECOND_URL, b""),
    ];
    let mut a = address;
    let mut i = 0usize;
    while i < out.len() {
        if let Some(((start, len), s)) = strings.iter().find(|((s, l), _)| (*s..s + l).contains(&a)) {
            let mut field = [0u8; 512];
            put_bytes(&mut field[..*len as usize], s);
            let from = (a - start) as usize;
            let k = (*len as usize - from).min(out.len() - i);
            out[i..i + k].copy_from_slice(&field[from..from + k]);
            i += k;
            a += k as u32;
            continue;
        }
        let v = read_local(shared, a).unwrap_or(0);
        let k = 4.min(out.len() - i);
        out[i..i + k].copy_from_slice(&v.to_be_bytes()[..k]);
        i += k;
        a += k as u32;
    }
    Ok(())
}

/// A 4-byte bootstrap register (or a word of a string region through
/// `read_memory`); `None` where there is none.
pub(super) fn read_local(shared: &Shared, a: u32) -> Option<u32> {
    use regmap::*;
    if !a.is_multiple_of(4) {
        return None;
    }
    let st = shared.lock();
    let ip = u32::from(shared.ip);
    Some(match a {
        VERSION => 0x0002_0000,
        // Big-endian, class transmitter.
        DEVICE_MODE => 0x8000_0000,
        MAC_HIGH => u32::from(u16::from_be_bytes([shared.mac[0], shared.mac[1]])),
        MAC_LOW => u32::from_be_bytes([shared.mac[2], shared.mac[3], shared.mac[4], shared.mac[5]]),
        // LLA and persistent IP.
        IP_CONFIG_SUPPORTED => 0x0000_0005,
        IP_CONFIG_CURRENT => 0x0000_0005,
        CURRENT_IP => ip,
        SUBNET_MASK => u32::from(shared.netmask),
        DEFAULT_GATEWAY => 0,
        NETWORK_INTERFACES => 1,
        MESSAGE_CHANNELS => 0,
        STREAM_CHANNELS => 1,
        // The standard numbers bits from the MSB (bit 0): user-defined name
        // (0), serial number (1), PACKETRESEND (29), WRITEMEM (30); bit 31,
        // concatenated commands, is not offered.
        GVCP_CAPABILITY => 0xC000_0006,
        HEARTBEAT_TIMEOUT => st.heartbeat_ms,
        TIMESTAMP_TICK_FREQUENCY_HIGH => (TIMESTAMP_TICK_HZ >> 32) as u32,
        TIMESTAMP_TICK_FREQUENCY_LOW => TIMESTAMP_TICK_HZ as u32,
        TIMESTAMP_CONTROL | TIMESTAMP_VALUE_HIGH | TIMESTAMP_VALUE_LOW => 0,
        GVCP_CONFIGURATION => 0,
        CCP => st.ccp,
        MCP | MCDA => 0,
        SCP0 => u32::from(st.stream_port),
        SCPS0 => st.packet_size,
        SCPD0 => st.packet_delay_ticks,
        SCDA0 => u32::from(st.stream_ip),
        SCSP0 => u32::from(shared.stream_source_port),
        SCC0 | SCCFG0 => 0,
        TL_PARAMS_LOCKED => 0,
        _ if (MANUFACTURER_NAME.0..FIRST_URL.0 + 2 * FIRST_URL.1).contains(&a) => 0,
        _ => return None,
    })
}

pub(super) fn write_local(shared: &Shared, a: u32, v: u32, host: SocketAddr) -> Result<(), Status> {
    use regmap::*;
    if !a.is_multiple_of(4) {
        return Err(Status::BadAlignment);
    }
    let mut st = shared.lock();
    match a {
        CCP => match (st.controller, v & 0x3) {
            (None, 0) => st.ccp = 0,
            (None, p) => {
                st.controller = Some(host);
                st.ccp = p;
                st.last_contact = Instant::now();
            }
            (Some(c), 0) if c == host => {
                st.controller = None;
                st.ccp = 0;
            }
            (Some(c), p) if c == host => st.ccp = p,
            _ => {
                st.stats.access_denied += 1;
                return Err(Status::AccessDenied);
            }
        },
        HEARTBEAT_TIMEOUT => st.heartbeat_ms = v.clamp(500, 600_000),
        SCP0 => st.stream_port = v as u16,
        SCPS0 => {
            let size = (v & 0xFFFF).clamp(MIN_PACKET_SIZE, MAX_PACKET_SIZE as u32);
            st.packet_size = size;
        }
        SCPD0 => st.packet_delay_ticks = v,
        SCDA0 => st.stream_ip = Ipv4Addr::from(v),
        TIMESTAMP_CONTROL | GVCP_CONFIGURATION | SCCFG0 | TL_PARAMS_LOCKED => {}
        _ if (USER_NAME.0..USER_NAME.0 + USER_NAME.1).contains(&a) => {
            let o = (a - USER_NAME.0) as usize;
            st.user_name[o..o + 4].copy_from_slice(&v.to_be_bytes());
        }
        _ if read_local_exists(a) => return Err(Status::WriteProtect),
        _ => return Err(Status::InvalidAddress),
    }
    Ok(())
}

pub(super) fn read_local_exists(a: u32) -> bool {
    a < regmap::FEATURE_BASE && (a <= regmap::SCCFG0 || a == regmap::TL_PARAMS_LOCKED)
}
