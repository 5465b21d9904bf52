use super::*;

fn p(x: f64, y: f64, z: f64) -> DVec3 {
    DVec3::new(x, y, z)
}

#[test]
fn viewer_feed_parses_both_formats() {
    let plain = |position_m| Update {
        position_m,
        seq: None,
    };
    let cases: [(&[u8], Update); 6] = [
        (b"0.8 -0.1 1.2", plain(p(0.8, -0.1, 1.2))),
        (b"  1,2, 3\r\n", plain(p(1.0, 2.0, 3.0))),
        (b"1e-3\t-100 100", plain(p(1e-3, -100.0, 100.0))),
        (
            br#"{"position_m": [0.5, 0, 1.25]}"#,
            plain(p(0.5, 0.0, 1.25)),
        ),
        (
            br#" {"seq": 18446744073709551615, "position_m": [-1, 2e1, 3]}"#,
            Update {
                position_m: p(-1.0, 20.0, 3.0),
                seq: Some(u64::MAX),
            },
        ),
        (
            br#"{"position_m":[1,1,1],"seq":null}"#,
            plain(p(1.0, 1.0, 1.0)),
        ),
    ];
    for (msg, want) in cases {
        assert_eq!(parse(msg), Ok(want), "{}", String::from_utf8_lossy(msg));
    }
}

#[test]
fn viewer_feed_rejects_bad_messages_saying_why() {
    let long = vec![b' '; MAX_MESSAGE_BYTES + 1];
    let three = "three numbers \"x y z\", world metres";
    let cases: [(&[u8], Rejected); 11] = [
        (b"", Rejected::Empty),
        (b" \r\n", Rejected::Empty),
        (&long, Rejected::TooLong),
        (b"1 2 \xff", Rejected::NotUtf8(4)),
        (
            b"1 2",
            Rejected::FieldCount {
                got: 2,
                want: three,
            },
        ),
        (
            b"1 2 3 4",
            Rejected::FieldCount {
                got: 4,
                want: three,
            },
        ),
        (
            b"1 x 3",
            Rejected::NotANumber {
                index: 1,
                text: "x".into(),
            },
        ),
        (
            b"0 100.5 0",
            Rejected::Position(PositionError::TooFar {
                index: 1,
                value: 100.5,
            }),
        ),
        (
            br#"{"position_m": [0, 0, -1e6]}"#,
            Rejected::Position(PositionError::TooFar {
                index: 2,
                value: -1e6,
            }),
        ),
        (b"{\"position_m\": [0, 0]}", Rejected::Json(String::new())),
        (
            b"{\"position_m\": [0, 0, 1], \"t\": 5}",
            Rejected::Json(String::new()),
        ),
    ];
    for (msg, want) in cases {
        let got = parse(msg);
        let shown = String::from_utf8_lossy(msg);
        match (&got, &want) {
            // JSON errors carry serde's text.
            (Err(Rejected::Json(e)), Rejected::Json(_)) => assert!(!e.is_empty()),
            _ => assert_eq!(got, Err(want), "{shown}"),
        }
    }
    for (msg, index) in [(&b"1 2 NaN"[..], 2), (b"inf 0 0", 0)] {
        let e = parse(msg).unwrap_err();
        assert!(
            matches!(e, Rejected::Position(PositionError::NotFinite { index: i, .. }) if i == index),
            "{e}"
        );
    }
    let e = parse(b"{\"position_m\": [0, 0, 1], \"t\": 5}").unwrap_err();
    assert!(e.to_string().contains("unknown field `t`"), "{e}");
    let e = parse(br#"{"position_m": [1e999, 0, 1]}"#).unwrap_err();
    assert!(matches!(e, Rejected::Json(_)), "{e}");
    let e = parse(br#"{"position_m": [1, 0, 1], "seq": -1}"#).unwrap_err();
    assert!(matches!(e, Rejected::Json(_)), "{e}");
}

#[test]
fn viewer_feed_sequence_numbers_must_grow_unless_the_tracker_restarted() {
    let t0 = Instant::now();
    let mut o = Order::plain();
    assert_eq!(o.take(Some(5), t0), Ok(()));
    let soon = t0 + Duration::from_millis(10);
    assert_eq!(
        o.take(Some(5), soon),
        Err(Rejected::Stale { seq: 5, last: 5 })
    );
    assert_eq!(
        o.take(Some(3), soon),
        Err(Rejected::Stale { seq: 3, last: 5 })
    );
    // Messages without a number are always taken and leave the order as it was.
    assert_eq!(o.take(None, soon), Ok(()));
    assert_eq!(o.take(Some(6), soon), Ok(()));
    // Silence since the last taken: a restarted tracker counting from 0.
    assert_eq!(o.take(Some(0), soon + RESTART_AFTER), Ok(()));
    assert_eq!(
        o.take(Some(0), soon + RESTART_AFTER),
        Err(Rejected::Stale { seq: 0, last: 0 })
    );
}

#[test]
fn the_mac_is_hmac_sha256_as_rfc_4231_computes_it() {
    // RFC 4231, test case 2: an independent reference for the MAC a tracker must send.
    let key = FeedKey::new(b"Jefe");
    let signed = key.sign("what do ya want for nothing?");
    assert_eq!(
        signed,
        "what do ya want for nothing? 5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843"
    );
}

#[test]
fn authenticated_messages_are_taken_only_with_the_right_mac_and_a_growing_number() {
    let key = FeedKey::new(&[7u8; 32]);
    let other = FeedKey::new(&[8u8; 32]);
    let msg = key.sign("42 0.8 -0.1 1.2");
    assert_eq!(
        key.parse(msg.as_bytes()),
        Ok(Update {
            position_m: p(0.8, -0.1, 1.2),
            seq: Some(42),
        })
    );
    // Upper-case hex and a trailing newline are fine.
    let (body, tag) = msg.rsplit_once(' ').unwrap();
    let shouted = format!("{body} {}\r\n", tag.to_uppercase());
    assert!(key.parse(shouted.as_bytes()).is_ok());
    let json = key.sign(r#"{"position_m": [0.5, 0, 1], "seq": 18446744073709551615}"#);
    assert_eq!(key.parse(json.as_bytes()).unwrap().seq, Some(u64::MAX));
    // A large number is taken exactly, not through a float.
    let big = key.sign("1766600000123456 0 0 1");
    assert_eq!(
        key.parse(big.as_bytes()).unwrap().seq,
        Some(1766600000123456)
    );

    let wrong = "wrong MAC: another key, or the message was changed";
    let none = "no MAC: the message must end in a space and 64 hex digits";
    let tampered = msg.replace("0.8", "0.9");
    for (m, want) in [
        (
            other.sign("42 0.8 -0.1 1.2"),
            Rejected::Unauthenticated(wrong),
        ),
        (tampered, Rejected::Unauthenticated(wrong)),
        (
            "42 0.8 -0.1 1.2".to_string(),
            Rejected::Unauthenticated(none),
        ),
        (
            format!("{body} {}", &tag[..63]),
            Rejected::Unauthenticated(none),
        ),
        (
            format!("{body} {}g", &tag[..63]),
            Rejected::Unauthenticated(none),
        ),
        ("0.8 -0.1 1.2".to_string(), Rejected::Unauthenticated(none)),
        (
            key.sign("0.8 -0.1 1.2"),
            Rejected::FieldCount {
                got: 3,
                want: "\"SEQ X Y Z\" before the MAC",
            },
        ),
        (key.sign(r#"{"position_m": [0, 0, 1]}"#), Rejected::NoSeq),
        (
            key.sign("4.5 0 0 1"),
            Rejected::NotANumber {
                index: 0,
                text: "4.5 (not a whole number)".into(),
            },
        ),
        (
            key.sign("43 0 0 500"),
            Rejected::Position(PositionError::TooFar {
                index: 2,
                value: 500.0,
            }),
        ),
    ] {
        assert_eq!(key.parse(m.as_bytes()), Err(want), "{m}");
    }

    // Replays: the same message again, or an older one, even after a long silence.
    let t0 = Instant::now();
    let mut o = Order::strict();
    let take = |o: &mut Order, m: &str, at| {
        let u = key.parse(m.as_bytes())?;
        o.take(u.seq, at)
    };
    assert_eq!(take(&mut o, &msg, t0), Ok(()));
    let later = t0 + 10 * RESTART_AFTER;
    assert_eq!(
        take(&mut o, &msg, later),
        Err(Rejected::Stale { seq: 42, last: 42 })
    );
    assert_eq!(
        take(&mut o, &key.sign("41 0 0 1"), later),
        Err(Rejected::Stale { seq: 41, last: 42 })
    );
    assert_eq!(take(&mut o, &key.sign("43 0 0 1"), later), Ok(()));
    assert_eq!(o.take(None, later), Err(Rejected::NoSeq));
    assert_eq!(format!("{key:?}"), "FeedKey(..)");
}
