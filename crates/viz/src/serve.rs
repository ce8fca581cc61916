//! Serving rerun's bundled web viewer from this process, for watching on a
//! machine with no display: a live run's stream ([`crate::Recorder`] with
//! [`crate::Sinks::serve_web`]) or a recorded `.rrd` file ([`serve_recording`]).
//!
//! Two servers run side by side: rerun's gRPC message proxy, which keeps a
//! bounded history (see [`DEFAULT_SERVER_MEMORY_LIMIT`]) so that a browser
//! opened late still sees the run from its start, and a small HTTP server
//! handing out the viewer's wasm, which ships inside the `rerun` crate (the
//! viewer works offline). The URL to open points the viewer at the stream.

use std::io::BufReader;
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rerun::external::re_log_encoding::DecoderApp;
use rerun::external::re_log_types::{LogMsg, StoreKind};
use rerun::grpc_server::GrpcServerSink;
use rerun::sink::LogSink;

use crate::VizError;

/// Default history kept by the served gRPC server for late-joining viewers:
/// beyond it the oldest messages are dropped, so streaming for hours does not
/// grow memory without bound.
pub const DEFAULT_SERVER_MEMORY_LIMIT: &str = "1GiB";

/// How long the gRPC server may take to start listening.
const GRPC_START_TIMEOUT: Duration = Duration::from_secs(10);

/// Options for serving rerun's web viewer from this process.
#[derive(Debug, Clone, PartialEq)]
pub struct ServeWebOptions {
    pub bind: IpAddr,
    /// gRPC port the viewer streams from; a free one when `None`.
    pub grpc_port: Option<u16>,
    /// HTTP port of the web viewer; a free one when `None`.
    pub web_port: Option<u16>,
    /// How much history the server keeps for late-joining viewers (e.g. "1GiB", "25%").
    pub memory_limit: String,
}

impl Default for ServeWebOptions {
    fn default() -> Self {
        Self {
            bind: IpAddr::from([127, 0, 0, 1]),
            grpc_port: None,
            web_port: None,
            memory_limit: DEFAULT_SERVER_MEMORY_LIMIT.to_owned(),
        }
    }
}

impl ServeWebOptions {
    /// The history limit in bytes; `None` when unlimited.
    pub fn history_limit_bytes(&self) -> Result<Option<u64>, VizError> {
        let limit = rerun::MemoryLimit::parse(&self.memory_limit)
            .map_err(|err| VizError::Serve(format!("bad history limit `{}`: {err}", self.memory_limit)))?;
        Ok(limit.is_limited().then(|| limit.as_bytes()))
    }
}

/// The web viewer served by this process; serving stops when dropped.
pub struct WebServer {
    url: String,
    grpc: SocketAddr,
    web: SocketAddr,
    _web: re_web_viewer_server::WebViewerServer,
}

impl std::fmt::Debug for WebServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WebServer").field("url", &self.url).finish()
    }
}

impl WebServer {
    /// The URL to open in a browser, with the viewer's `?url=` already pointing at the stream.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// Where the gRPC stream listens (as reachable from this machine).
    pub fn grpc_addr(&self) -> SocketAddr {
        self.grpc
    }

    /// Where the web viewer's HTTP server listens (as reachable from this machine).
    pub fn web_addr(&self) -> SocketAddr {
        self.web
    }
}

/// Starts rerun's gRPC server and the bundled web viewer; returns the sink that feeds the
/// stream and the web server. Both are listening when this returns.
pub(crate) fn serve_web(options: &ServeWebOptions) -> Result<(GrpcServerSink, WebServer), VizError> {
    let memory_limit = match options.history_limit_bytes()? {
        Some(bytes) => rerun::MemoryLimit::from_bytes(bytes),
        None => rerun::MemoryLimit::UNLIMITED,
    };
    let (grpc_port, web_port) = pick_ports(options)?;
    // The viewer's page and the stream are different origins; rerun only lets
    // localhost pages read the stream unless told otherwise.
    let cors_allowed_origins =
        if options.bind.is_loopback() { Vec::new() } else { vec![format!("*://*:{web_port}")] };
    let server_options = rerun::ServerOptions { memory_limit, cors_allowed_origins, ..Default::default() };
    let sink = GrpcServerSink::new(&options.bind.to_string(), grpc_port, server_options)
        .map_err(|err| VizError::Serve(err.to_string()))?;

    let host = reachable_host(options.bind);
    let grpc = SocketAddr::new(host, grpc_port);
    let web_addr = SocketAddr::new(host, web_port);
    wait_until_listening(grpc, GRPC_START_TIMEOUT)?;

    let proxy = format!("rerun+http://{grpc}/proxy");
    let web = rerun::serve_web_viewer(rerun::web_viewer::WebViewerConfig {
        bind_ip: options.bind.to_string(),
        web_port: re_web_viewer_server::WebViewerServerPort(web_port),
        connect_to: vec![proxy.clone()],
        open_browser: false,
        ..Default::default()
    })
    .map_err(|err| VizError::Serve(err.to_string()))?;
    let url = format!("http://{web_addr}/?url={proxy}");
    Ok((sink, WebServer { url, grpc, web: web_addr, _web: web }))
}

/// The ports to serve on: the requested ones if they are free, else free ones (distinct).
fn pick_ports(options: &ServeWebOptions) -> Result<(u16, u16), VizError> {
    let bind = options.bind;
    let claim = |port: Option<u16>| -> Result<TcpListener, VizError> {
        TcpListener::bind((bind, port.unwrap_or(0))).map_err(|err| match port {
            Some(port) => VizError::Serve(format!("cannot listen on {}: {err}", SocketAddr::new(bind, port))),
            None => VizError::Serve(format!("no free port on {bind}: {err}")),
        })
    };
    if options.grpc_port.is_some() && options.grpc_port == options.web_port {
        return Err(VizError::Serve(format!(
            "the gRPC and web ports must differ (both {})",
            options.grpc_port.unwrap_or_default()
        )));
    }
    // Hold both listeners at once so two free ports cannot coincide; release them just before use.
    let grpc = claim(options.grpc_port)?;
    let web = claim(options.web_port)?;
    let port = |listener: &TcpListener| {
        listener.local_addr().map(|addr| addr.port()).map_err(|err| VizError::Serve(err.to_string()))
    };
    Ok((port(&grpc)?, port(&web)?))
}

/// The address a browser on this machine uses to reach a server bound to `bind`.
fn reachable_host(bind: IpAddr) -> IpAddr {
    match bind {
        IpAddr::V4(ip) if ip.is_unspecified() => IpAddr::V4(Ipv4Addr::LOCALHOST),
        IpAddr::V6(ip) if ip.is_unspecified() => IpAddr::V6(Ipv6Addr::LOCALHOST),
        ip => ip,
    }
}

/// Waits until something accepts connections at `addr` (rerun starts its gRPC server on a
/// thread and only logs a failure to bind).
fn wait_until_listening(addr: SocketAddr, timeout: Duration) -> Result<(), VizError> {
    let start = Instant::now();
    loop {
        if TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_ok() {
            return Ok(());
        }
        if start.elapsed() > timeout {
            return Err(VizError::Serve(format!(
                "the gRPC server did not start listening on {addr} within {} s",
                timeout.as_secs()
            )));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Why a recording cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("{}: recording not found", path.display())]
    NotFound { path: PathBuf },
    #[error("{}: cannot read: {message}", path.display())]
    Unreadable { path: PathBuf, message: String },
    #[error("{}: not a valid rerun recording ({message})", path.display())]
    Corrupt { path: PathBuf, message: String },
    #[error("{}: the recording holds no data", path.display())]
    Empty { path: PathBuf },
}

/// A decoded `.rrd` file: every message in file order.
#[derive(Debug)]
pub struct RecordingFile {
    path: PathBuf,
    messages: Vec<LogMsg>,
    application_ids: Vec<String>,
    size_bytes: u64,
    truncated: Option<String>,
}

impl RecordingFile {
    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn num_messages(&self) -> usize {
        self.messages.len()
    }

    /// The application ids of the recordings in the file (e.g. `sightline`), in order of appearance.
    pub fn application_ids(&self) -> &[String] {
        &self.application_ids
    }

    /// Size of the file on disk.
    pub fn size_bytes(&self) -> u64 {
        self.size_bytes
    }

    /// Why decoding stopped early, when the file is cut short (e.g. the run was killed)
    /// but its beginning is a readable recording.
    pub fn truncated(&self) -> Option<&str> {
        self.truncated.as_deref()
    }
}

/// Reads and decodes a whole `.rrd` file, so that a bad file is reported before anything is served.
///
/// A file that is not a rerun recording, or holds no recording, is an error; one whose tail
/// is damaged keeps what was decoded before the damage (see [`RecordingFile::truncated`]).
pub fn read_recording(path: &Path) -> Result<RecordingFile, RecordingError> {
    let file = std::fs::File::open(path).map_err(|err| match err.kind() {
        std::io::ErrorKind::NotFound => RecordingError::NotFound { path: path.to_owned() },
        _ => RecordingError::Unreadable { path: path.to_owned(), message: err.to_string() },
    })?;
    let metadata = file
        .metadata()
        .map_err(|err| RecordingError::Unreadable { path: path.to_owned(), message: err.to_string() })?;
    if metadata.is_dir() {
        return Err(RecordingError::Unreadable {
            path: path.to_owned(),
            message: "is a directory".to_owned(),
        });
    }
    let corrupt = |message: String| RecordingError::Corrupt { path: path.to_owned(), message };
    let mut decoder =
        DecoderApp::decode_eager(BufReader::new(file)).map_err(|err| corrupt(err.to_string()))?;

    let mut messages = Vec::new();
    let mut application_ids: Vec<String> = Vec::new();
    let mut truncated = None;
    for msg in decoder.by_ref() {
        match msg {
            Ok(msg) => {
                if let LogMsg::SetStoreInfo(info) = &msg
                    && info.info.store_id.kind() == StoreKind::Recording
                {
                    let id = info.info.store_id.application_id().to_string();
                    if !application_ids.contains(&id) {
                        application_ids.push(id);
                    }
                }
                messages.push(msg);
            }
            Err(err) if application_ids.is_empty() => return Err(corrupt(err.to_string())),
            Err(err) => {
                truncated = Some(err.to_string());
                break;
            }
        }
    }
    // The decoder stops quietly at a message cut off by the end of the file.
    let decoded = decoder.num_bytes_processed();
    if truncated.is_none() && decoded < metadata.len() {
        truncated = Some(format!("the last {} bytes do not form a whole message", metadata.len() - decoded));
    }
    if application_ids.is_empty() {
        return match truncated {
            Some(message) => Err(corrupt(message)),
            None => Err(RecordingError::Empty { path: path.to_owned() }),
        };
    }
    Ok(RecordingFile {
        path: path.to_owned(),
        messages,
        application_ids,
        size_bytes: metadata.len(),
        truncated,
    })
}

/// A recording served to the web viewer; serving stops when dropped.
pub struct ServedRecording {
    web: WebServer,
    _sink: GrpcServerSink,
}

impl std::fmt::Debug for ServedRecording {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ServedRecording").field("web", &self.web).finish_non_exhaustive()
    }
}

impl ServedRecording {
    pub fn web_server(&self) -> &WebServer {
        &self.web
    }
}

/// Serves a decoded recording to the web viewer, exactly as recorded (its application and
/// recording ids, its blueprint). Every message is in the server's history when this returns.
pub fn serve_recording(
    recording: RecordingFile,
    options: &ServeWebOptions,
) -> Result<ServedRecording, VizError> {
    let (sink, web) = serve_web(options)?;
    sink.send_all(recording.messages);
    sink.flush_blocking(Duration::from_secs(60)).map_err(|err| VizError::Serve(err.to_string()))?;
    Ok(ServedRecording { web, _sink: sink })
}
