use super::*;

#[test]
fn axis_masks() {
    assert_eq!(AxisMask::only(0), Some(AxisMask::ASCENSION));
    assert_eq!(AxisMask::only(1), Some(AxisMask::DECLINATION));
    assert_eq!(AxisMask::only(2), None);
    assert!(AxisMask::BOTH.contains(1) && !AxisMask::ASCENSION.contains(1));
}

#[test]
fn texts_name_the_constants() {
    assert!(VERSION_EXPECTED.ends_with(&format!("({VERSION})")));
    assert_eq!(
        DRIVE_RANGE,
        format!("-{DRIVE_LIMIT_HZ}..={DRIVE_LIMIT_HZ} Hz")
    );
}

#[test]
fn counts_unwrap_across_the_32_bit_wrap() {
    let mut u = CountUnwrapper::default();
    assert_eq!(u.last(), None);
    assert_eq!(u.unwrap(i32::MAX - 1), i64::from(i32::MAX) - 1);
    assert_eq!(u.unwrap(i32::MIN + 1), i64::from(i32::MAX) + 2);
    assert_eq!(u.unwrap(i32::MAX), i64::from(i32::MAX));
    assert_eq!(u.last(), Some(i64::from(i32::MAX)));
    let mut d = CountUnwrapper::default();
    assert_eq!(d.unwrap(-5), -5);
    assert_eq!(d.unwrap(7), 7);
}

#[test]
fn edge_age_on_the_wire() {
    assert_eq!(edge_age_to_wire(Some(0.000_123_4)), 123);
    assert_eq!(edge_age_to_wire(Some(0.0)), 0);
    assert_eq!(edge_age_to_wire(Some(0.065_534)), 65_534);
    assert_eq!(edge_age_to_wire(Some(0.065_535)), EDGE_AGE_UNKNOWN);
    assert_eq!(edge_age_to_wire(Some(3.0)), EDGE_AGE_UNKNOWN);
    assert_eq!(edge_age_to_wire(None), EDGE_AGE_UNKNOWN);
    assert_eq!(edge_age_to_wire(Some(f64::NAN)), EDGE_AGE_UNKNOWN);
    assert_eq!(edge_age_to_wire(Some(-1e-6)), EDGE_AGE_UNKNOWN);
    let back = edge_age_from_wire(123).expect("known");
    assert!((back - 123e-6).abs() < 1e-15, "{back}");
    assert_eq!(edge_age_from_wire(EDGE_AGE_UNKNOWN), None);
}

pub(crate) fn samples() -> Vec<Message> {
    vec![
        Message::EStop { source: 9 },
        Message::Sync { cycle: 0xDEAD_BEEF },
        Message::MountCommand {
            command: MountCommandKind::Enable,
            axes: AxisMask::BOTH,
        },
        Message::Heartbeat {
            node: 2,
            role: NodeRole::Driver,
            state: NodeState::Operational,
            errors: FaultCode::CommandTimeout.bit(),
            counter: 7,
        },
        Message::Fault {
            node: 2,
            code: FaultCode::CommandTimeout,
            detail: 3,
        },
        Message::EncoderSample {
            node: 1,
            counts: -123_456,
            seq: 65_535,
            edge_age_us: 120,
        },
        Message::DriveCommand {
            node: 2,
            hz: -350_000,
            seq: 42,
        },
        Message::DriveStatus {
            node: 2,
            state: DriveState::Enabled,
            faults: 0,
            seq: 42,
            applied_hz: 160_000,
        },
        Message::Setpoint {
            node: 3,
            mode: SetpointMode::Position,
            seq: 5,
            value: -90.5,
        },
        Message::AxisStatus {
            node: 3,
            mode: SetpointMode::Velocity,
            state: AxisState::Running,
            faults: 0,
            setpoint: 10.0,
        },
        Message::AxisTelemetry {
            node: 3,
            position_deg: 12.25,
            velocity_deg_s: -0.004166,
        },
        Message::PositionRamp {
            node: 3,
            position_deg: 90.25,
            rate_deg_s: -0.5,
        },
        Message::TelescopeGoto {
            ra_h: 6.7525,
            dec_deg: -16.75,
        },
        Message::TelescopeTrack {
            mode: TrackMode::Custom,
            ra_rate_arcsec_s: 15.5,
            dec_rate_arcsec_s: -1.25,
        },
        Message::TelescopeCommand {
            command: TelescopeCommandKind::Park,
        },
        Message::TelescopeStatus {
            state: TelescopeState::Tracking,
            pier_side: PierSideCode::West,
            track: TrackMode::Sidereal,
            refusal: RefusalCode::BelowHorizon,
            time_to_target_s: 12.5,
            following_error_arcsec: 1.5,
        },
        Message::TelescopeTarget {
            ra_h: 0.0,
            dec_deg: 90.0,
        },
        Message::TelescopeReply {
            request: TelescopeRequest::Goto,
            refusal: RefusalCode::Collision,
            pier_side: PierSideCode::West,
        },
        Message::TelescopeSync {
            ra_h: 5.9195,
            dec_deg: 7.4071,
        },
        Message::TelescopeGuide {
            direction: GuideDirection::West,
            duration_ms: 1500,
        },
        Message::TelescopeMove {
            axis: TelescopeAxis::Declination,
            rate_deg_s: -0.25,
        },
        Message::TelescopeMotion {
            guiding: 0b0101,
            moving: 0b10,
            guide_left_ra_ms: 120,
            guide_left_dec_ms: 65535,
            flags: 0b01,
        },
        Message::TelescopeGotoAltAz {
            alt_deg: 45.5,
            az_deg: 359.75,
        },
        Message::TelescopeSet {
            key: SettingKey::UtcOffset,
            value: -2.5,
        },
        Message::TelescopeSetting {
            key: SettingKey::Longitude,
            value: -74.0661,
        },
        Message::TelescopeDestination {
            ra_h: 5.9195,
            dec_deg: 7.4071,
        },
        Message::TelescopeModelTerm {
            term: ModelTerm::MA,
            observations: 20,
            value_arcsec: 122.3,
            sigma_arcsec: 2.0,
        },
        Message::TelescopePosition {
            ra_h: 23.999,
            dec_deg: -89.5,
        },
        Message::TelescopeHorizontal {
            alt_deg: -4.6,
            az_deg: 359.9,
        },
        Message::TelescopeClock {
            utc_s: 1_797_523_200,
            utc_us: 999_999,
        },
        Message::NodeTiming {
            node: 3,
            metric: TimingMetric::Cycle,
            p50_us: 12,
            p99_us: 48,
            p999_us: 310,
        },
        Message::NodeTimingTail {
            node: 3,
            metric: TimingMetric::Cycle,
            p9999_us: 980,
            max_us: u16::MAX,
            over_budget: 2,
        },
    ]
}

#[test]
fn telescope_frames_refuse_bad_places_and_rates() {
    for (ra, dec) in [(24.0, 0.0), (-0.1, 0.0), (1.0, 90.5), (f32::NAN, 0.0)] {
        let m = Message::TelescopeGoto {
            ra_h: ra,
            dec_deg: dec,
        };
        assert!(m.encode().is_err(), "{m:?}");
        let mut data = [0u8; 8];
        data[..4].copy_from_slice(&ra.to_le_bytes());
        data[4..].copy_from_slice(&dec.to_le_bytes());
        let f = RawFrame::new(frame_id(10, Command::TelescopeGoto), &data).expect("frame");
        assert!(matches!(
            Message::decode(&f),
            Err(DecodeError::OutOfRange { .. })
        ));
    }
    let fast = Message::TelescopeTrack {
        mode: TrackMode::Custom,
        ra_rate_arcsec_s: 150.0,
        dec_rate_arcsec_s: 0.0,
    };
    assert!(fast.encode().is_err());
    // Saturating, non-negative status fields.
    let st = Message::TelescopeStatus {
        state: TelescopeState::Slewing,
        pier_side: PierSideCode::East,
        track: TrackMode::Off,
        refusal: RefusalCode::None,
        time_to_target_s: 1e9,
        following_error_arcsec: f32::NAN,
    };
    let back = Message::decode(&st.encode().expect("encode")).expect("decode");
    assert!(
        matches!(back, Message::TelescopeStatus { time_to_target_s, following_error_arcsec, .. }
        if time_to_target_s == 6553.5 && following_error_arcsec == 6553.5)
    );
}

/// The frames of [`samples`] byte for byte, as protocol version 2 laid them out before the
/// catalogue was a single declaration: the wire format must not move. (Version 3 only added
/// `TelescopeState::Manual`; protocol 4 adds guide, move, motion and alt/az; the heartbeat
/// carries the version; protocol 5 adds the motion flags, position, horizontal and clock;
/// protocol 6 the fault codes `Impostor` and `BusFlood`; protocol 7 the node timing frames;
/// protocol 8 the telescope block; protocol 9 `PositionRamp`.)
#[test]
fn frames_are_byte_identical_to_the_documented_layouts() {
    let golden: [(u16, &str); 32] = [
        (0x000, "09"),
        (0x001, "EFBEADDE"),
        (0x002, "0203"),
        (0x043, "0202010000000709"),
        (0x044, "010003000000"),
        (0x025, "C01DFEFFFFFF7800"),
        (0x046, "D0A8FAFF2A00"),
        (0x047, "02002A0000710200"),
        (0x068, "020005000000B5C2"),
        (0x069, "0101000000002041"),
        (0x06A, "00004441F18288BB"),
        // Protocol 9: the moving position setpoint.
        (0x06B, "0080B442000000BF"),
        // Protocol 8: the telescope block, 0x600 + n.
        (0x600, "7B14D840000086C1"),
        (0x601, "040083FF00007841"),
        (0x602, "01"),
        (0x603, "030101017D000F00"),
        (0x604, "000000000000B442"),
        (0x605, "000201"),
        // Protocol 3: TelescopeSync.
        (0x606, "8B6CBD40F706ED40"),
        // Protocol 4: guide, move, motion, alt/az.
        (0x607, "03DC05"),
        (0x608, "0100000080BE"),
        (0x609, "05027800FFFF01"),
        (0x60A, "0000364200E0B343"),
        (0x60B, "03000000000020C0"),
        (0x60C, "01000000D82194C2"),
        (0x60D, "8B6CBD40F706ED40"),
        (0x60E, "04149A99F4421400"),
        // Protocol 5: motion flags (above), position, horizontal, clock.
        (0x60F, "F4FDBF410000B3C2"),
        (0x610, "333393C033F3B343"),
        (0x611, "0007246B3F420F00"),
        // Protocol 7: node timing.
        (0x07D, "020C003000360100"),
        (0x07E, "02D403FFFF020000"),
    ];
    let got: Vec<(u16, String)> = samples()
        .iter()
        .map(|m| {
            let f = m.encode().expect("encode");
            (f.id, f.data().iter().map(|b| format!("{b:02X}")).collect())
        })
        .collect();
    let want: Vec<(u16, String)> = golden.iter().map(|(i, d)| (*i, d.to_string())).collect();
    assert_eq!(got, want);
}

#[test]
fn every_message_round_trips() {
    let covered: std::collections::BTreeSet<Command> =
        samples().iter().map(|m| m.command()).collect();
    assert_eq!(
        covered.len(),
        Command::ALL.len(),
        "a sample of every message"
    );
    for m in samples() {
        let f = m.encode().expect("encode");
        assert_eq!(f.data().len(), m.command().dlc(), "{m:?}");
        assert_eq!(Message::decode(&f).expect("decode"), m);
    }
}

#[test]
fn ids_follow_the_node_command_layout_with_broadcasts_first() {
    assert_eq!(frame_id(0, Command::EStop), 0x000);
    assert_eq!(frame_id(0, Command::Sync), 0x001);
    assert_eq!(frame_id(2, Command::DriveCommand), 0x046);
    let lowest_node_frame = Command::ALL
        .iter()
        .filter(|c| !c.is_broadcast())
        .map(|c| frame_id(1, *c))
        .min();
    assert!(lowest_node_frame > Some(frame_id(0, Command::MountCommand)));
}

#[test]
fn wrong_length_is_rejected_with_names() {
    let f = RawFrame::new(frame_id(2, Command::DriveCommand), &[0, 0, 0]).expect("frame");
    let e = Message::decode(&f).expect_err("short");
    assert_eq!(
        e,
        DecodeError::WrongLength {
            message: "DriveCommand",
            expected: 6,
            got: 3
        }
    );
}

#[test]
fn out_of_range_and_non_finite_values_are_rejected() {
    let mut p = [0u8; 6];
    p[..4].copy_from_slice(&400_000i32.to_le_bytes());
    let f = RawFrame::new(frame_id(2, Command::DriveCommand), &p).expect("frame");
    assert!(matches!(
        Message::decode(&f),
        Err(DecodeError::OutOfRange { field: "hz", .. })
    ));
    let mut p = [1u8, 0, 0, 0, 0, 0, 0, 0];
    p[4..].copy_from_slice(&f32::NAN.to_le_bytes());
    let f = RawFrame::new(frame_id(3, Command::Setpoint), &p).expect("frame");
    assert!(matches!(
        Message::decode(&f),
        Err(DecodeError::OutOfRange { field: "value", .. })
    ));
    assert!(
        Message::Setpoint {
            node: 3,
            mode: SetpointMode::Velocity,
            seq: 0,
            value: f32::INFINITY
        }
        .encode()
        .is_err()
    );
    assert!(
        Message::DriveCommand {
            node: 0,
            hz: 0,
            seq: 0
        }
        .encode()
        .is_err(),
        "node 0 is broadcast only"
    );
}

#[test]
fn unknown_ids_and_enum_values_are_rejected() {
    let f = RawFrame::new(frame_id(5, Command::EStop) | 0x1F, &[]).expect("frame");
    assert!(matches!(
        Message::decode(&f),
        Err(DecodeError::UnknownId { .. })
    ));
    let f = RawFrame::new(frame_id(5, Command::Sync), &[0; 4]).expect("frame");
    assert!(
        matches!(Message::decode(&f), Err(DecodeError::UnknownId { .. })),
        "SYNC only at node 0"
    );
    let f = RawFrame::new(frame_id(0, Command::MountCommand), &[9, 1]).expect("frame");
    assert!(matches!(
        Message::decode(&f),
        Err(DecodeError::OutOfRange {
            field: "command",
            ..
        })
    ));
    let f = RawFrame::new(frame_id(0, Command::MountCommand), &[0, 4]).expect("frame");
    assert!(matches!(
        Message::decode(&f),
        Err(DecodeError::OutOfRange { field: "axes", .. })
    ));
}

#[test]
fn arbitrary_bytes_never_panic() {
    // Deterministic sweep of ids and payload patterns.
    let mut x: u32 = 1;
    for _ in 0..200_000 {
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        let id = (x & 0x7FF) as u16;
        let len = (x >> 11) as usize % 9;
        let bytes = x.to_le_bytes();
        let payload: Vec<u8> = (0..len)
            .map(|i| bytes[i % 4].wrapping_mul(i as u8 + 1))
            .collect();
        let f = RawFrame::new(id, &payload).expect("frame");
        let _ = Message::decode(&f);
    }
}

/// The typed codec and the layout table agree byte for byte (the DBC is generated from the
/// table, so this ties the DBC to the codec).
#[test]
fn layout_table_describes_the_encoded_bytes() {
    for m in samples() {
        let frame = m.encode().expect("encode");
        let fields = layout(m.command());
        let mut at = 0;
        let mut values = Vec::new();
        for fl in fields {
            let b = &frame.data()[at..at + fl.bytes()];
            values.push(match fl.kind {
                FieldKind::U8 => f64::from(b[0]),
                FieldKind::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
                FieldKind::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
                FieldKind::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                FieldKind::I32 => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                FieldKind::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            });
            at += fl.bytes();
        }
        assert_eq!(at, frame.data().len());
        let expect: Vec<f64> = match m {
            Message::EStop { source } => vec![source.into()],
            Message::Sync { cycle } => vec![cycle.into()],
            Message::MountCommand { command, axes } => {
                vec![(command as u8).into(), axes.bits().into()]
            }
            Message::Heartbeat {
                role,
                state,
                errors,
                counter,
                ..
            } => vec![
                (role as u8).into(),
                (state as u8).into(),
                errors.into(),
                counter.into(),
                VERSION.into(),
            ],
            Message::Fault { code, detail, .. } => vec![(code as u8).into(), detail.into()],
            Message::EncoderSample {
                counts,
                seq,
                edge_age_us,
                ..
            } => vec![counts.into(), seq.into(), edge_age_us.into()],
            Message::DriveCommand { hz, seq, .. } => vec![hz.into(), seq.into()],
            Message::DriveStatus {
                state,
                faults,
                seq,
                applied_hz,
                ..
            } => vec![
                (state as u8).into(),
                faults.into(),
                seq.into(),
                applied_hz.into(),
            ],
            Message::Setpoint {
                mode, seq, value, ..
            } => vec![(mode as u8).into(), 0.0, seq.into(), value.into()],
            Message::AxisStatus {
                mode,
                state,
                faults,
                setpoint,
                ..
            } => vec![
                (mode as u8).into(),
                (state as u8).into(),
                faults.into(),
                setpoint.into(),
            ],
            Message::AxisTelemetry {
                position_deg,
                velocity_deg_s,
                ..
            } => vec![position_deg.into(), velocity_deg_s.into()],
            Message::PositionRamp {
                position_deg,
                rate_deg_s,
                ..
            } => vec![position_deg.into(), rate_deg_s.into()],
            Message::TelescopeGoto { ra_h, dec_deg, .. }
            | Message::TelescopeTarget { ra_h, dec_deg, .. }
            | Message::TelescopeSync { ra_h, dec_deg, .. } => {
                vec![ra_h.into(), dec_deg.into()]
            }
            Message::TelescopeTrack {
                mode,
                ra_rate_arcsec_s,
                dec_rate_arcsec_s,
                ..
            } => vec![
                (mode as u8).into(),
                0.0,
                (f64::from(dec_rate_arcsec_s) * 100.0).round(),
                ra_rate_arcsec_s.into(),
            ],
            Message::TelescopeCommand { command, .. } => vec![(command as u8).into()],
            Message::TelescopeGuide {
                direction,
                duration_ms,
                ..
            } => vec![(direction as u8).into(), duration_ms.into()],
            Message::TelescopeMove {
                axis, rate_deg_s, ..
            } => vec![(axis as u8).into(), 0.0, rate_deg_s.into()],
            Message::TelescopeMotion {
                guiding,
                moving,
                guide_left_ra_ms,
                guide_left_dec_ms,
                flags,
                ..
            } => vec![
                guiding.into(),
                moving.into(),
                guide_left_ra_ms.into(),
                guide_left_dec_ms.into(),
                flags.into(),
            ],
            Message::TelescopePosition { ra_h, dec_deg, .. } => {
                vec![ra_h.into(), dec_deg.into()]
            }
            Message::TelescopeHorizontal {
                alt_deg, az_deg, ..
            } => {
                vec![alt_deg.into(), az_deg.into()]
            }
            Message::TelescopeClock { utc_s, utc_us, .. } => vec![utc_s.into(), utc_us.into()],
            Message::NodeTiming {
                metric,
                p50_us,
                p99_us,
                p999_us,
                ..
            } => vec![
                (metric as u8).into(),
                p50_us.into(),
                p99_us.into(),
                p999_us.into(),
                0.0,
            ],
            Message::NodeTimingTail {
                metric,
                p9999_us,
                max_us,
                over_budget,
                ..
            } => vec![
                (metric as u8).into(),
                p9999_us.into(),
                max_us.into(),
                over_budget.into(),
                0.0,
            ],
            Message::TelescopeGotoAltAz {
                alt_deg, az_deg, ..
            } => vec![alt_deg.into(), az_deg.into()],
            Message::TelescopeSet { key, value, .. }
            | Message::TelescopeSetting { key, value, .. } => {
                vec![(key as u8).into(), 0.0, 0.0, 0.0, value.into()]
            }
            Message::TelescopeReply {
                request,
                refusal,
                pier_side,
                ..
            } => vec![
                (request as u8).into(),
                (refusal as u8).into(),
                (pier_side as u8).into(),
            ],
            Message::TelescopeDestination { ra_h, dec_deg, .. } => {
                vec![ra_h.into(), dec_deg.into()]
            }
            Message::TelescopeModelTerm {
                term,
                observations,
                value_arcsec,
                sigma_arcsec,
                ..
            } => vec![
                (term as u8).into(),
                observations.into(),
                value_arcsec.into(),
                (f64::from(sigma_arcsec) * 10.0).round(),
            ],
            Message::TelescopeStatus {
                state,
                pier_side,
                track,
                refusal,
                time_to_target_s,
                following_error_arcsec,
                ..
            } => vec![
                (state as u8).into(),
                (pier_side as u8).into(),
                (track as u8).into(),
                (refusal as u8).into(),
                (f64::from(time_to_target_s) * 10.0).round(),
                (f64::from(following_error_arcsec) * 10.0).round(),
            ],
        };
        assert_eq!(values, expect, "{m:?}");
    }
}

/// The telescope block holds the telescope's messages with room for many more, and no node
/// frame, of any node id, reaches into it.
#[test]
fn the_telescope_block_has_room_and_no_node_frame_enters_it() {
    let used = Command::ALL.iter().filter(|c| c.is_telescope()).count();
    let room = 0x800 - usize::from(TELESCOPE_BASE) - used;
    assert!(room >= 32, "{room} telescope ids free");
    for c in Command::ALL {
        let nodes = if c.is_broadcast() {
            0..=0
        } else {
            1..=MAX_NODE
        };
        for node in nodes {
            let id = frame_id(node, c);
            assert_eq!(
                id >= TELESCOPE_BASE,
                c.is_telescope(),
                "{c:?} at node {node}"
            );
            assert!(id <= 0x7FF);
        }
    }
}
