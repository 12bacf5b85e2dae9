//! `semlink-edge probe`: the cameras this build can see and their modes.

use serde::Serialize;

#[derive(Debug, Serialize)]
pub struct CameraMode {
    pub stream: String,
    pub format: String,
    pub width: u32,
    pub height: u32,
    pub fps: Vec<f32>,
}

#[derive(Debug, Serialize)]
pub struct Camera {
    pub backend: &'static str,
    /// What to put in the config (`source.device`) to open it.
    pub uri: String,
    pub name: String,
    pub modes: Vec<CameraMode>,
}

#[derive(Debug, Serialize)]
pub struct ProbeReport {
    pub cameras: Vec<Camera>,
    /// Backends not compiled in, or that failed to start, and why.
    pub unavailable: Vec<String>,
}

pub fn probe() -> ProbeReport {
    let mut report = ProbeReport {
        cameras: Vec::new(),
        unavailable: Vec::new(),
    };
    #[cfg(feature = "v4l2")]
    match super::v4l2::probe() {
        Ok(mut cams) => report.cameras.append(&mut cams),
        Err(e) => report.unavailable.push(format!("v4l2: {e}")),
    }
    #[cfg(not(feature = "v4l2"))]
    report
        .unavailable
        .push("v4l2: not in this build (cargo feature `v4l2`)".into());
    #[cfg(feature = "openni2")]
    match super::openni2::probe() {
        Ok(mut cams) => report.cameras.append(&mut cams),
        Err(e) => report.unavailable.push(format!("openni2: {e}")),
    }
    #[cfg(not(feature = "openni2"))]
    report
        .unavailable
        .push("openni2: not in this build (cargo feature `openni2`, glibc builds only)".into());
    report
}

impl ProbeReport {
    pub fn table(&self) -> String {
        let mut out = String::new();
        if self.cameras.is_empty() {
            out.push_str("no cameras found\n");
        }
        for cam in &self.cameras {
            out.push_str(&format!("{} {}  ({})\n", cam.backend, cam.uri, cam.name));
            for m in &cam.modes {
                let fps: Vec<String> = m.fps.iter().map(|f| format!("{f:.0}")).collect();
                out.push_str(&format!(
                    "    {:<6} {:<12} {:>5}x{:<5} {} fps\n",
                    m.stream,
                    m.format,
                    m.width,
                    m.height,
                    if fps.is_empty() {
                        "?".to_string()
                    } else {
                        fps.join("/")
                    }
                ));
            }
        }
        for u in &self.unavailable {
            out.push_str(&format!("unavailable: {u}\n"));
        }
        out
    }
}
