//! The MAVLink mission protocol onto a running loop's waypoints.
//!
//! Upload: MISSION_COUNT from an allowed ground station, then the bridge asks for each item
//! (MISSION_REQUEST_INT, again every `RESEND` until it comes), each MISSION_ITEM_INT is
//! checked and turned into a NED waypoint about home, and when the last has
//! come the mission goes to the loop (`mission/<loop>`); MISSION_ACK ACCEPTED follows once
//! the loop says it flies it. Waypoint commands (NAV_WAYPOINT, and NAV_TAKEOFF / NAV_LAND as
//! points to fly to) in the global frames (relative altitude, or above mean sea level) or
//! local NED; anything else is refused with the MAV_MISSION_RESULT that names it.
//! Download (MISSION_REQUEST_LIST, MISSION_REQUEST_INT): the mission the loop flies.

use mavlink::dialects::common::*;

use super::telemetry::Home;
use flightloop_runtime::msg::MAX_MISSION;

/// How long to wait for an item before asking again [ms], and before giving up [ms].
pub const RESEND_MS: u64 = 500;
pub const GIVE_UP_MS: u64 = 5000;

/// NED [m] of a mission item, or the result that refuses it.
pub fn item_ned(
    home: &Home,
    frame: MavFrame,
    command: MavCmd,
    x: f64,
    y: f64,
    z: f64,
    x_is_int: bool,
) -> Result<[f64; 3], MavMissionResult> {
    use MavCmd::*;
    if !matches!(
        command,
        MAV_CMD_NAV_WAYPOINT | MAV_CMD_NAV_TAKEOFF | MAV_CMD_NAV_LAND
    ) {
        return Err(MavMissionResult::MAV_MISSION_UNSUPPORTED);
    }
    // MISSION_ITEM_INT carries degrees x 1e7 in global frames, metres x 1e4 in local ones.
    let global = |lat: f64, lon: f64| -> [f64; 2] {
        let (lat, lon) = match x_is_int {
            true => (lat * 1e-7, lon * 1e-7),
            false => (lat, lon),
        };
        let r = 6_371_007.2;
        [
            (lat - home.lat_deg).to_radians() * r,
            (lon - home.lon_deg).to_radians() * r * home.lat_deg.to_radians().cos(),
        ]
    };
    // The *_INT frames are superseded by the plain ones (MAVLink, 2024) but ground stations
    // still send them.
    #[allow(deprecated)]
    let ned = match frame {
        MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT => {
            let [n, e] = global(x, y);
            [n, e, -z]
        }
        MavFrame::MAV_FRAME_GLOBAL | MavFrame::MAV_FRAME_GLOBAL_INT => {
            let [n, e] = global(x, y);
            [n, e, -(z - home.alt_m)]
        }
        MavFrame::MAV_FRAME_LOCAL_NED => match x_is_int {
            true => [x * 1e-4, y * 1e-4, z],
            false => [x, y, z],
        },
        _ => return Err(MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME),
    };
    if !ned.iter().all(|v| v.is_finite() && v.abs() < 1e6) {
        return Err(MavMissionResult::MAV_MISSION_INVALID);
    }
    Ok(ned)
}

/// MISSION_ITEM_INT of waypoint `ned` (number `seq` of the mission), in the global frame
/// with relative altitude, as QGroundControl shows a plan.
pub fn item_int(home: &Home, seq: u16, ned: [f64; 3], current: bool, to: (u8, u8)) -> MavMessage {
    let (lat, lon) = home.lat_lon(ned[0], ned[1]);
    MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
        param1: 0.0,
        param2: 0.0,
        param3: 0.0,
        param4: f32::NAN,
        x: (lat * 1e7).round() as i32,
        y: (lon * 1e7).round() as i32,
        z: (-ned[2]) as f32,
        seq,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        target_system: to.0,
        target_component: to.1,
        frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
        current: current as u8,
        autocontinue: 1,
    })
}

/// An upload in progress.
#[derive(Debug, Clone)]
pub struct Upload {
    pub from: std::net::SocketAddr,
    pub system: u32,
    pub component: u8,
    pub count: u16,
    pub items: Vec<[f64; 3]>,
    /// When the next item was last asked for [ms since the upload began], and since when
    /// it has been waited for.
    pub asked_ms: u64,
    pub waiting_since_ms: u64,
}

/// What an upload needs next.
#[derive(Debug, PartialEq)]
pub enum Step {
    /// Ask for item `seq`.
    Request(u16),
    /// Every item is in.
    Done,
    /// Refuse with this result and drop the upload.
    Refuse(MavMissionResult),
}

impl Upload {
    /// Starts an upload of `count` items, or refuses it.
    pub fn start(
        from: std::net::SocketAddr,
        system: u32,
        component: u8,
        count: u16,
    ) -> Result<Upload, MavMissionResult> {
        match count as usize {
            0 => Err(MavMissionResult::MAV_MISSION_INVALID),
            n if n > MAX_MISSION => Err(MavMissionResult::MAV_MISSION_NO_SPACE),
            _ => Ok(Upload {
                from,
                system,
                component,
                count,
                items: Vec::with_capacity(count as usize),
                asked_ms: 0,
                waiting_since_ms: 0,
            }),
        }
    }

    /// Item `seq` arrived as `ned` (or refused) at `now_ms`.
    pub fn item(&mut self, seq: u16, ned: Result<[f64; 3], MavMissionResult>, now_ms: u64) -> Step {
        if seq as usize != self.items.len() {
            // A repeat of one already taken, or one too far: ask again for the one needed.
            return Step::Request(self.items.len() as u16);
        }
        match ned {
            Err(r) => Step::Refuse(r),
            Ok(p) => {
                self.items.push(p);
                self.waiting_since_ms = now_ms;
                match self.items.len() == self.count as usize {
                    true => Step::Done,
                    false => Step::Request(self.items.len() as u16),
                }
            }
        }
    }

    /// At `now_ms` with no item: ask again, or give up.
    pub fn tick(&mut self, now_ms: u64) -> Option<Step> {
        if now_ms.saturating_sub(self.waiting_since_ms) > GIVE_UP_MS {
            return Some(Step::Refuse(
                MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
            ));
        }
        (now_ms.saturating_sub(self.asked_ms) >= RESEND_MS).then(|| {
            self.asked_ms = now_ms;
            Step::Request(self.items.len() as u16)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HOME: Home = Home {
        lat_deg: 47.397742,
        lon_deg: 8.545594,
        alt_m: 488.0,
    };

    #[test]
    fn a_global_item_is_its_offset_from_home() {
        let (lat, lon) = HOME.lat_lon(12.0, -7.0);
        let ned = item_ned(
            &HOME,
            MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            (lat * 1e7).round(),
            (lon * 1e7).round(),
            15.0,
            true,
        )
        .unwrap();
        // 1e-7 deg is 1.1 cm of latitude.
        assert!(
            (ned[0] - 12.0).abs() < 0.02 && (ned[1] + 7.0).abs() < 0.02,
            "{ned:?}"
        );
        assert_eq!(ned[2], -15.0);
        let amsl = item_ned(
            &HOME,
            MavFrame::MAV_FRAME_GLOBAL,
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            lat,
            lon,
            500.0,
            false,
        )
        .unwrap();
        assert!((amsl[2] + 12.0).abs() < 1e-9);
        let local = item_ned(
            &HOME,
            MavFrame::MAV_FRAME_LOCAL_NED,
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            30_000.0,
            -20_000.0,
            -4.0,
            true,
        )
        .unwrap();
        assert_eq!(local, [3.0, -2.0, -4.0]);
    }

    #[test]
    fn other_commands_and_frames_are_refused_by_name() {
        let r = item_ned(
            &HOME,
            MavFrame::MAV_FRAME_GLOBAL,
            MavCmd::MAV_CMD_DO_SET_SERVO,
            0.0,
            0.0,
            0.0,
            false,
        );
        assert_eq!(r, Err(MavMissionResult::MAV_MISSION_UNSUPPORTED));
        let r = item_ned(
            &HOME,
            MavFrame::MAV_FRAME_BODY_FRD,
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            0.0,
            0.0,
            0.0,
            false,
        );
        assert_eq!(r, Err(MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME));
        let r = item_ned(
            &HOME,
            MavFrame::MAV_FRAME_LOCAL_NED,
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            f64::NAN,
            0.0,
            0.0,
            false,
        );
        assert_eq!(r, Err(MavMissionResult::MAV_MISSION_INVALID));
    }

    #[test]
    fn an_upload_asks_for_each_item_in_turn() {
        let from = "127.0.0.1:1".parse().unwrap();
        assert!(Upload::start(from, 255, 190, 0).is_err());
        assert_eq!(
            Upload::start(from, 255, 190, 33).unwrap_err(),
            MavMissionResult::MAV_MISSION_NO_SPACE
        );
        let mut u = Upload::start(from, 255, 190, 2).unwrap();
        assert_eq!(
            u.item(1, Ok([0.0; 3]), 10),
            Step::Request(0),
            "out of order"
        );
        assert_eq!(u.item(0, Ok([1.0; 3]), 20), Step::Request(1));
        assert_eq!(u.item(0, Ok([1.0; 3]), 30), Step::Request(1), "a repeat");
        assert_eq!(u.tick(600), Some(Step::Request(1)), "asked again");
        assert_eq!(u.item(1, Ok([2.0; 3]), 700), Step::Done);
        assert_eq!(u.items, vec![[1.0; 3], [2.0; 3]]);
        let mut v = Upload::start(from, 255, 190, 2).unwrap();
        assert_eq!(
            v.tick(GIVE_UP_MS + 1),
            Some(Step::Refuse(
                MavMissionResult::MAV_MISSION_OPERATION_CANCELLED
            ))
        );
    }
}
