//! The device's register space as a GigE Vision host sees it: the
//! standard's bootstrap registers (GigE Vision 2.x, section "Bootstrap
//! registers"; all big-endian, 4-byte aligned), the UGCP features mapped
//! one register block each, and the GenICam XML in device memory.
//!
//! Each feature `id` has a block of [`FEATURE_STRIDE`] bytes at
//! [`feature_address`]; its value occupies the first [`register_len`]
//! bytes, big-endian: Integer i64 (8), Float IEEE-754 f64 (8), Boolean
//! u32 0/1 (4), Enumeration u32 wire code (4), Command u32 (4; writing 1
//! executes, reads 0), String NUL-padded bytes (256).

use crate::protocol::features::FeatureType;

// --- Bootstrap registers (addresses) --------------------------------------

pub const VERSION: u32 = 0x0000;
pub const DEVICE_MODE: u32 = 0x0004;
pub const MAC_HIGH: u32 = 0x0008;
pub const MAC_LOW: u32 = 0x000C;
pub const IP_CONFIG_SUPPORTED: u32 = 0x0010;
pub const IP_CONFIG_CURRENT: u32 = 0x0014;
pub const CURRENT_IP: u32 = 0x0024;
pub const SUBNET_MASK: u32 = 0x0034;
pub const DEFAULT_GATEWAY: u32 = 0x0044;
/// Strings of the bootstrap block: (address, length in bytes).
pub const MANUFACTURER_NAME: (u32, u32) = (0x0048, 32);
pub const MODEL_NAME: (u32, u32) = (0x0068, 32);
pub const DEVICE_VERSION: (u32, u32) = (0x0088, 32);
pub const MANUFACTURER_INFO: (u32, u32) = (0x00A8, 48);
pub const SERIAL_NUMBER: (u32, u32) = (0x00D8, 16);
pub const USER_NAME: (u32, u32) = (0x00E8, 16);
/// `Local:<file>;<address hex>;<length hex>` of the GenICam XML.
pub const FIRST_URL: (u32, u32) = (0x0200, 512);
pub const SECOND_URL: (u32, u32) = (0x0400, 512);
pub const NETWORK_INTERFACES: u32 = 0x0600;
pub const MESSAGE_CHANNELS: u32 = 0x0900;
pub const STREAM_CHANNELS: u32 = 0x0904;
pub const GVCP_CAPABILITY: u32 = 0x0934;
/// Milliseconds without a GVCP command before the control privilege ends.
pub const HEARTBEAT_TIMEOUT: u32 = 0x0938;
pub const TIMESTAMP_TICK_FREQUENCY_HIGH: u32 = 0x093C;
pub const TIMESTAMP_TICK_FREQUENCY_LOW: u32 = 0x0940;
pub const TIMESTAMP_CONTROL: u32 = 0x0944;
pub const TIMESTAMP_VALUE_HIGH: u32 = 0x0948;
pub const TIMESTAMP_VALUE_LOW: u32 = 0x094C;
pub const GVCP_CONFIGURATION: u32 = 0x0954;
/// Control channel privilege: bit 0 exclusive, bit 1 control.
pub const CCP: u32 = 0x0A00;
pub const MCP: u32 = 0x0B00;
pub const MCDA: u32 = 0x0B10;
/// Stream channel 0: host port (bits 15:0), packet size (bits 15:0; bit 31
/// fire a test packet, bit 30 do not fragment), packet delay (timestamp
/// ticks), destination address, source port (read only), capability,
/// configuration.
pub const SCP0: u32 = 0x0D00;
pub const SCPS0: u32 = 0x0D04;
pub const SCPD0: u32 = 0x0D08;
pub const SCDA0: u32 = 0x0D18;
pub const SCSP0: u32 = 0x0D1C;
pub const SCC0: u32 = 0x0D20;
pub const SCCFG0: u32 = 0x0D24;

/// Timestamps count nanoseconds (`timestamp_frequency_hz` of the table).
pub const TIMESTAMP_TICK_HZ: u64 = 1_000_000_000;

// --- Manufacturer-specific registers ----------------------------------------

/// `TLParamsLocked` of the GenICam XML (u32, 0 or 1): hosts set it while
/// they stream so that the device can refuse changes to what the stream
/// depends on (size, pixel format, packet size). It is not a UGCP feature,
/// so it gets the first address of the manufacturer-specific space (the
/// standard keeps 0x0000..0xA000 for itself), below the feature blocks.
pub const TL_PARAMS_LOCKED: u32 = 0x0000_A000;
const _: () = assert!(TL_PARAMS_LOCKED >= 0xA000 && TL_PARAMS_LOCKED + 4 <= FEATURE_BASE);

// --- Features -------------------------------------------------------------

/// Start of the feature blocks (manufacturer-specific space).
pub const FEATURE_BASE: u32 = 0x0001_0000;
/// Bytes per feature block.
pub const FEATURE_STRIDE: u32 = 0x100;
/// Bytes of a String feature's register.
pub const STRING_REGISTER_LEN: u32 = 256;

/// Address of the register of feature `id`.
pub const fn feature_address(id: u16) -> u32 {
    FEATURE_BASE + id as u32 * FEATURE_STRIDE
}

/// Bytes of a feature's value register.
pub const fn register_len(ty: FeatureType) -> u32 {
    match ty {
        FeatureType::Integer | FeatureType::Float => 8,
        FeatureType::Boolean | FeatureType::Enumeration | FeatureType::Command => 4,
        FeatureType::String => STRING_REGISTER_LEN,
    }
}

/// The feature whose register block holds `address`, and the offset in it.
pub fn feature_at(address: u32) -> Option<(u16, u32)> {
    let rel = address.checked_sub(FEATURE_BASE)?;
    let id = u16::try_from(rel / FEATURE_STRIDE).ok()?;
    Some((id, rel % FEATURE_STRIDE))
}

// --- GenICam XML ------------------------------------------------------------

/// Where the GenICam XML lies in device memory (read with READMEM), past
/// the last feature block (0x0100_FF00).
pub const XML_ADDRESS: u32 = 0x0200_0000;
/// File name in the first URL register.
pub const XML_FILE_NAME: &str = "Undique-UQ1.xml";

/// The first URL register's text for an XML of `len` bytes.
pub fn xml_url(len: usize) -> String {
    format!("Local:{XML_FILE_NAME};{XML_ADDRESS:x};{len:x}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn feature_blocks_do_not_overlap_the_xml_or_each_other() {
        assert!(feature_address(u16::MAX) + FEATURE_STRIDE <= XML_ADDRESS);
        for ty in [FeatureType::Integer, FeatureType::String, FeatureType::Command] {
            assert!(register_len(ty) <= FEATURE_STRIDE);
        }
        assert_eq!(feature_at(feature_address(0x0142) + 4), Some((0x0142, 4)));
        assert_eq!(feature_at(0x0D04), None);
        assert_eq!(xml_url(0x1234), "Local:Undique-UQ1.xml;2000000;1234");
    }

    #[test]
    fn tl_params_locked_is_past_the_bootstrap_space_and_before_the_features() {
        assert_eq!(feature_at(TL_PARAMS_LOCKED), None);
    }
}
