//! MAVLink 2 `VISION_POSITION_ESTIMATE` (#102), the message an autopilot (PX4, ArduPilot)
//! fuses as an external position. One message only: written by hand (framing + X.25 CRC)
//! instead of pulling in a generated dialect crate for it.

use nalgebra::Isometry3;

/// `VISION_POSITION_ESTIMATE`'s id and CRC extra (MAVLink `common.xml`).
pub const VISION_POSITION_ESTIMATE_ID: u32 = 102;
pub const VISION_POSITION_ESTIMATE_CRC_EXTRA: u8 = 158;
const STX_V2: u8 = 0xFD;
/// MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY.
pub const COMPONENT_ID: u8 = 197;

/// CRC-16/MCRF4XX ("X.25" in MAVLink's documentation).
pub fn crc_x25(bytes: &[u8], mut crc: u16) -> u16 {
    for &b in bytes {
        let mut tmp = b ^ (crc & 0xFF) as u8;
        tmp ^= tmp << 4;
        crc = (crc >> 8) ^ (u16::from(tmp) << 8) ^ (u16::from(tmp) << 3) ^ (u16::from(tmp) >> 4);
    }
    crc
}

/// One framed message: position and roll/pitch/yaw of `world_from_camera` as estimated (an
/// autopilot would need the camera-to-body and world-to-NED transforms applied first).
pub fn vision_position_estimate(
    sequence: u8,
    system_id: u8,
    usec: u64,
    world_from_camera: &Isometry3<f64>,
) -> Vec<u8> {
    let t = world_from_camera.translation.vector;
    let (roll, pitch, yaw) = world_from_camera.rotation.euler_angles();
    let mut payload = Vec::with_capacity(32);
    payload.extend_from_slice(&usec.to_le_bytes());
    for v in [t.x, t.y, t.z, roll, pitch, yaw] {
        payload.extend_from_slice(&(v as f32).to_le_bytes());
    }
    // MAVLink 2 drops trailing zero bytes of the payload (receivers zero-fill), keeping one.
    while payload.len() > 1 && payload.last() == Some(&0) {
        payload.pop();
    }
    let id = VISION_POSITION_ESTIMATE_ID.to_le_bytes();
    let mut frame = vec![
        STX_V2,
        payload.len() as u8,
        0, // incompatibility flags (no signing)
        0, // compatibility flags
        sequence,
        system_id,
        COMPONENT_ID,
        id[0],
        id[1],
        id[2],
    ];
    frame.extend_from_slice(&payload);
    let crc = crc_x25(&frame[1..], 0xFFFF);
    let crc = crc_x25(&[VISION_POSITION_ESTIMATE_CRC_EXTRA], crc);
    frame.extend_from_slice(&crc.to_le_bytes());
    frame
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_matches_the_standard_check_value() {
        // CRC-16/MCRF4XX check value of "123456789".
        assert_eq!(crc_x25(b"123456789", 0xFFFF), 0x6F91);
    }

    #[test]
    fn frame_layout_and_checksum() {
        let pose = Isometry3::translation(1.0, -2.0, 0.5);
        let frame = vision_position_estimate(7, 1, 123_456, &pose);
        assert_eq!(frame[0], STX_V2);
        let len = frame[1] as usize;
        // Zero rotation: roll, pitch, yaw are zero and truncated away.
        assert_eq!(len, 8 + 3 * 4);
        assert_eq!(frame.len(), 10 + len + 2);
        assert_eq!(&frame[7..10], &[102, 0, 0]);
        assert_eq!(
            u64::from_le_bytes(frame[10..18].try_into().unwrap()),
            123_456
        );
        assert_eq!(f32::from_le_bytes(frame[18..22].try_into().unwrap()), 1.0);
        assert_eq!(f32::from_le_bytes(frame[22..26].try_into().unwrap()), -2.0);
        let crc = crc_x25(&frame[1..10 + len], 0xFFFF);
        let crc = crc_x25(&[VISION_POSITION_ESTIMATE_CRC_EXTRA], crc);
        assert_eq!(&frame[10 + len..], &crc.to_le_bytes());
    }
}
