//! Serving an [`Emulator`] on a pseudo-terminal, so the real `serial::SerialBus` (and the
//! `armpilot` binary with `--port <slave path>`) can talk to it as to a board on a ttyUSB.

use super::{Emulator, lock};
use std::io::{Read, Write};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Open a pseudo-terminal in raw mode: the master, and the slave's path (closed, for a
/// driver to open like a serial port).
pub fn open_pty() -> std::io::Result<(OwnedFd, PathBuf)> {
    let (mut m, mut s) = (-1, -1);
    // SAFETY: plain libc calls on valid out-pointers; the fds are owned right after.
    let (master, slave) = unsafe {
        let mut raw: libc::termios = std::mem::zeroed();
        libc::cfmakeraw(&mut raw);
        if libc::openpty(&mut m, &mut s, std::ptr::null_mut(), &raw, std::ptr::null()) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        (OwnedFd::from_raw_fd(m), OwnedFd::from_raw_fd(s))
    };
    let mut name = [0 as libc::c_char; 128];
    // SAFETY: fcntl on our own fds; ttyname_r writes at most `name.len()` bytes.
    let rc = unsafe {
        libc::fcntl(master.as_raw_fd(), libc::F_SETFD, libc::FD_CLOEXEC);
        libc::ttyname_r(slave.as_raw_fd(), name.as_mut_ptr(), name.len())
    };
    if rc != 0 {
        return Err(std::io::Error::from_raw_os_error(rc));
    }
    // SAFETY: ttyname_r succeeded, so `name` holds a NUL-terminated string.
    let path = unsafe { std::ffi::CStr::from_ptr(name.as_ptr()) };
    Ok((master, PathBuf::from(path.to_string_lossy().into_owned())))
}

/// An emulator answering on a pty master from a background thread.
pub struct PtyServer {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<OwnedFd>>,
    slave: PathBuf,
    emu: Arc<Mutex<Emulator>>,
}

impl PtyServer {
    /// A new pty with `emu` behind it; open [`slave_path`](Self::slave_path) as the port.
    pub fn spawn(emu: Arc<Mutex<Emulator>>) -> std::io::Result<PtyServer> {
        let (master, slave) = open_pty()?;
        PtyServer::serve(master, slave, emu)
    }

    /// Serve `emu` on an open pty `master` whose slave is at `slave_path`.
    pub fn serve(
        master: OwnedFd,
        slave_path: PathBuf,
        emu: Arc<Mutex<Emulator>>,
    ) -> std::io::Result<PtyServer> {
        let stop = Arc::new(AtomicBool::new(false));
        let (stop2, emu2) = (stop.clone(), emu.clone());
        let thread = std::thread::Builder::new()
            .name("ssc32-pty".into())
            .spawn(move || serve_loop(master, &stop2, &emu2))?;
        Ok(PtyServer {
            stop,
            thread: Some(thread),
            slave: slave_path,
            emu,
        })
    }

    /// Path of the pty slave: the port for a driver to open.
    pub fn slave_path(&self) -> &Path {
        &self.slave
    }

    /// The emulator being served.
    pub fn emulator(&self) -> &Arc<Mutex<Emulator>> {
        &self.emu
    }

    /// Stop answering; returns the master, so the port stays open but silent while it is
    /// kept (drop it to hang up the slave).
    pub fn stop(mut self) -> Option<OwnedFd> {
        self.stop.store(true, Ordering::SeqCst);
        self.thread.take()?.join().ok()
    }
}

impl Drop for PtyServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn serve_loop(master: OwnedFd, stop: &AtomicBool, emu: &Mutex<Emulator>) -> OwnedFd {
    let mut file = std::fs::File::from(master);
    let mut buf = [0u8; 256];
    let mut answer = [0u8; 256];
    while !stop.load(Ordering::SeqCst) {
        let mut pfd = libc::pollfd {
            fd: file.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd.
        let ready = unsafe { libc::poll(&mut pfd, 1, 10) };
        if ready <= 0 || pfd.revents & libc::POLLIN == 0 {
            if pfd.revents & (libc::POLLHUP | libc::POLLERR) != 0 {
                // No slave open (between two runs of a driver): wait for the next open.
                std::thread::sleep(Duration::from_millis(5));
            }
            continue;
        }
        let n = match file.read(&mut buf) {
            Ok(0) | Err(_) => {
                std::thread::sleep(Duration::from_millis(5));
                continue;
            }
            Ok(n) => n,
        };
        let len = {
            let mut e = lock(emu);
            e.feed(&buf[..n]);
            e.read_output(&mut answer)
        };
        if len > 0 {
            let _ = file.write_all(&answer[..len]);
        }
    }
    OwnedFd::from(file)
}
