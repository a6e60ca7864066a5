//! `buttons::open` for each backend, through the traits the control loop uses.

use armpilot::buttons::{
    self, ButtonBackend, ButtonError, ButtonEvent, ButtonsConfig, LedConfig, LedState,
};
use std::io::Write;
use std::time::Duration;

fn config(backend: ButtonBackend) -> ButtonsConfig {
    ButtonsConfig {
        backend,
        task_pins: vec![],
        stop_pin: None,
        debounce_ms: 30,
        fifo: None,
        leds: None,
    }
}

#[test]
fn none_backend_never_fires_and_records_leds() {
    let (mut b, mut leds) = buttons::open(&config(ButtonBackend::None)).unwrap();
    for i in 0..100 {
        assert_eq!(b.poll(Duration::from_millis(i * 10)), None);
    }
    leds.show(LedState::Running(1), Duration::ZERO).unwrap();
    leds.show(LedState::Fault, Duration::ZERO).unwrap();
}

#[test]
fn fifo_backend_delivers_keys_through_the_selector() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("buttons");
    let mut cfg = config(ButtonBackend::Fifo);
    cfg.fifo = Some(path.display().to_string());
    let (mut b, mut leds) = buttons::open(&cfg).unwrap();
    leds.show(LedState::Idle, Duration::ZERO).unwrap(); // logged, no GPIO needed
    std::fs::OpenOptions::new()
        .write(true)
        .open(&path)
        .unwrap()
        .write_all(b"4\n")
        .unwrap();
    assert_eq!(b.poll(Duration::from_secs(1)), Some(ButtonEvent::Task(3)));
    // A task and stop in one poll window: stop wins.
    std::fs::OpenOptions::new()
        .write(true)
        .open(&path)
        .unwrap()
        .write_all(b"2 s\n")
        .unwrap();
    assert_eq!(b.poll(Duration::from_secs(2)), Some(ButtonEvent::Stop));
    assert_eq!(b.poll(Duration::from_secs(3)), None);
}

#[test]
fn fifo_backend_errors_name_the_path() {
    let mut cfg = config(ButtonBackend::Fifo);
    cfg.fifo = Some("/nonexistent-armpilot-dir/buttons".into());
    let e = buttons::open(&cfg).err().unwrap();
    assert!(
        matches!(e, ButtonError::Dev { .. })
            && e.to_string().contains("/nonexistent-armpilot-dir/buttons"),
        "{e}"
    );
}

#[test]
fn gpio_backend_off_a_raspberry_pi_is_a_clear_error() {
    if std::path::Path::new("/dev/gpiomem").exists() {
        return; // a real Pi: nothing to show here
    }
    let mut cfg = config(ButtonBackend::Gpio);
    cfg.task_pins = vec![5, 6, 13];
    cfg.stop_pin = Some(21);
    cfg.leds = Some(LedConfig::PerTask {
        pins: vec![12, 16, 20],
    });
    let e = buttons::open(&cfg).err().unwrap();
    assert!(
        matches!(e, ButtonError::Gpio(_)) && e.to_string().contains("group gpio"),
        "{e}"
    );
    // LEDs configured on a dev backend still need GPIO: refused the same way, not ignored.
    let mut cfg = config(ButtonBackend::Stdin);
    cfg.leds = Some(LedConfig::Status { pin: 12 });
    assert!(matches!(
        buttons::open(&cfg).err().unwrap(),
        ButtonError::Gpio(_)
    ));
}

/// Garbage into the FIFO (a flood) is consumed a bounded amount per poll, so a tick is
/// never stalled by it, and a real key behind it still gets through.
#[test]
fn a_fifo_flood_is_read_a_bounded_amount_per_poll_and_keys_still_arrive() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("buttons");
    let mut cfg = config(ButtonBackend::Fifo);
    cfg.fifo = Some(path.display().to_string());
    let (mut b, _leds) = buttons::open(&cfg).unwrap();
    let mut w = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
    let garbage = b"garbage!!\n".repeat(400); // 4000 bytes of bad lines
    w.write_all(&garbage).unwrap();
    w.write_all(b"3\n").unwrap();
    drop(w);
    let mut polls = 0;
    let got = loop {
        polls += 1;
        assert!(polls < 100, "the key never arrived");
        if let Some(e) = b.poll(Duration::from_millis(10 * polls)) {
            break e;
        }
    };
    assert_eq!(got, ButtonEvent::Task(2));
    assert!(
        polls as usize > 4000 / buttons::dev::MAX_DRAIN_BYTES,
        "{polls} polls: each reads at most {} bytes",
        buttons::dev::MAX_DRAIN_BYTES
    );
}
