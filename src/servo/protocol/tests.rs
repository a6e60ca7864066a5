//! Exact byte strings of the SSC-32U grammar, ranges, and answer parsing.

use super::*;

fn t(channel: u8, pulse_us: u16, speed: Option<u16>) -> ServoTarget {
    ServoTarget {
        channel,
        pulse_us,
        speed_us_per_s: speed,
    }
}

#[test]
fn group_move_bytes() {
    let mut out = Command::new();
    encode_group_move(
        &[t(0, 1500, None), t(31, 2500, Some(300)), t(5, 500, None)],
        Some(250),
        &mut out,
    )
    .unwrap();
    assert_eq!(out.as_slice(), b"#0P1500#31P2500S300#5P500T250\r");
    encode_group_move(&[t(3, 1000, Some(65535))], None, &mut out).unwrap();
    assert_eq!(out.as_slice(), b"#3P1000S65535\r");
    encode_group_move(&[t(1, 1234, None)], Some(0), &mut out).unwrap();
    assert_eq!(out.as_slice(), b"#1P1234T0\r");
    encode_group_move(&[t(1, 1234, None)], Some(65535), &mut out).unwrap();
    assert_eq!(out.as_slice(), b"#1P1234T65535\r");
}

#[test]
fn longest_group_move_fits() {
    let all: heapless::Vec<ServoTarget, 32> = (0..32).map(|c| t(c, 2500, Some(65535))).collect();
    let mut out = Command::new();
    encode_group_move(&all, Some(65535), &mut out).unwrap();
    assert!(out.ends_with(b"#31P2500S65535T65535\r"));
}

#[test]
fn other_commands_bytes() {
    let mut out = Command::new();
    encode_query_status(&mut out);
    assert_eq!(out.as_slice(), b"Q\r");
    encode_version(&mut out);
    assert_eq!(out.as_slice(), b"VER\r");
    encode_query_pulse(17, &mut out).unwrap();
    assert_eq!(out.as_slice(), b"QP17\r");
    encode_stop(4, &mut out).unwrap();
    assert_eq!(out.as_slice(), b"STOP 4\r");
    encode_release(30, &mut out).unwrap();
    assert_eq!(out.as_slice(), b"#30P0\r");
}

#[test]
fn out_of_range_is_invalid_and_names_the_problem() {
    let mut out = Command::new();
    let e = encode_group_move(&[t(32, 1500, None)], None, &mut out)
        .unwrap_err()
        .to_string();
    assert!(e.contains("channel 32"), "{e}");
    let e = encode_group_move(&[t(2, 499, None)], None, &mut out)
        .unwrap_err()
        .to_string();
    assert!(e.contains("499"), "{e}");
    assert!(encode_group_move(&[t(2, 2501, None)], None, &mut out).is_err());
    assert!(encode_group_move(&[t(2, 0, None)], None, &mut out).is_err());
    assert!(encode_group_move(&[t(2, 1500, Some(0))], None, &mut out).is_err());
    assert!(encode_group_move(&[], Some(10), &mut out).is_err());
    assert!(matches!(
        encode_query_pulse(40, &mut out),
        Err(ServoError::Invalid { .. })
    ));
    assert!(encode_stop(32, &mut out).is_err());
    assert!(encode_release(255, &mut out).is_err());
}

#[test]
fn parse_round_trips_encoded_moves() {
    let targets = [t(0, 1500, None), t(31, 2500, Some(300))];
    let mut out = Command::new();
    encode_group_move(&targets, Some(250), &mut out).unwrap();
    let line = &out[..out.len() - 1];
    let Some(Request::GroupMove {
        targets: got,
        time_ms,
    }) = parse_line(line)
    else {
        panic!()
    };
    assert_eq!(got.as_slice(), &targets);
    assert_eq!(time_ms, Some(250));
}

#[test]
fn parse_accepts_what_the_board_accepts() {
    assert_eq!(parse_line(b"ver"), Some(Request::Version));
    assert_eq!(parse_line(b"Q"), Some(Request::Query));
    assert_eq!(parse_line(b"QP 7"), Some(Request::QueryPulse(7)));
    assert_eq!(parse_line(b"STOP 3"), Some(Request::Stop(3)));
    assert!(matches!(
        parse_line(b"#4 P0"),
        Some(Request::GroupMove { .. })
    ));
    assert!(matches!(
        parse_line(b"#1P1500 #2P900 T1000"),
        Some(Request::GroupMove {
            time_ms: Some(1000),
            ..
        })
    ));
}

#[test]
fn parse_rejects_junk() {
    for line in [
        &b""[..],
        b"HELLO",
        b"#1",
        b"#1P",
        b"#1P400",
        b"#32P1500",
        b"#1P1500X",
        b"#1P1500T70000",
        b"QP",
        b"QP99",
        b"VERX",
        b"#1P99999999999999",
        b"STOP",
    ] {
        assert_eq!(
            parse_line(line),
            None,
            "{:?}",
            String::from_utf8_lossy(line)
        );
    }
}

#[test]
fn version_answer_is_its_first_line_trimmed_and_bounded() {
    assert_eq!(
        decode_version(b" SSC32-V2.50USB\r\n").as_str(),
        "SSC32-V2.50USB"
    );
    assert_eq!(decode_version(b"").as_str(), "");
    let long = [b'A'; 100];
    assert_eq!(decode_version(&long).len(), 64);
}
