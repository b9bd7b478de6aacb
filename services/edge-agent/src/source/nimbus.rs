//! `nimbus:HOST[:PORT]`: a pieye Nimbus 3D's websocket stream, `ws://HOST:8080/stream`.
//!
//! Each binary message is one image. It opens with a header of little-endian `f32` values
//! (as pieye's `NimbusClient.py` reads it): `[0]` version, `[1]` header size in bytes, `[2]`
//! image type (1 = raw), `[3]` ROI width, `[4]` ROI height, `[5]` top, `[6]` left, `[7]` number
//! of sequences, `[8]` frames per second, `[9]` temperature, `[12]` frame counter. A raw image
//! is the whole message read as little-endian `u16` of shape `(sequences, height, width)`, the
//! header lying over the first samples of sequence 0. The agent takes sequences 0 to 3 as the
//! taps `h(0), h(pi/2), h(pi), h(3pi/2)`; the pixels under the header carry no measurement and
//! are marked saturated (full scale), which every later stage reads as invalid. Processed
//! images (amplitude and distance) carry no taps and are refused with the way to switch the
//! sensor to raw mode. Before it connects, the agent asks the sensor for raw images through
//! its JSON-RPC service ([`switch_to_raw_mode`]). Frame times come from the header's frame
//! counter and rate where it has them ([`FrameClock`]).

use std::time::{Duration, Instant};

use futures_util::StreamExt;
use nirf_tof::{SensorSpec, TapFrame};
use tokio_tungstenite::tungstenite::Message;

use super::{CapturedFrame, SensorDescription, SourceError};

/// The raw image type in the header.
pub const IMAGE_TYPE_RAW: u32 = 1;

/// The Nimbus 3D's 12-bit full scale.
const NIMBUS_FULL_SCALE: u16 = 4095;

/// How long the agent waits for the next image (as `NimbusClient.py`'s receive timeout).
const RECEIVE_TIMEOUT: Duration = Duration::from_secs(3);

/// The header fields the agent reads.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NimbusHeader {
    /// Header version.
    pub version: f32,
    /// Header size, bytes.
    pub header_bytes: usize,
    /// Image type bits (1 = raw).
    pub image_type: u32,
    /// ROI width, pixels.
    pub width: u32,
    /// ROI height, pixels.
    pub height: u32,
    /// Sequences in a raw image.
    pub sequences: u32,
    /// Frame rate, when the header has it.
    pub fps: Option<f32>,
    /// The sensor's frame counter, when the header has it.
    pub frame_counter: Option<u32>,
}

/// A parsed raw image: its header, the taps, and how many samples were above full scale
/// (clamped to it).
#[derive(Debug, Clone, PartialEq)]
pub struct NimbusImage {
    /// The header.
    pub header: NimbusHeader,
    /// Taps, sequences 0 to 3.
    pub taps: TapFrame,
    /// Samples above full scale, clamped.
    pub clamped: usize,
}

fn header_f32(buf: &[u8], i: usize) -> Option<f32> {
    buf.get(4 * i..4 * i + 4)
        .and_then(|b| <[u8; 4]>::try_from(b).ok())
        .map(f32::from_le_bytes)
}

fn whole(v: f32, what: &str, lo: u32, hi: u32) -> Result<u32, String> {
    if v.is_finite() && v.fract() == 0.0 && v >= lo as f32 && v <= hi as f32 {
        Ok(v as u32)
    } else {
        Err(format!(
            "header {what} is {v}, expected a whole number in {lo}..={hi}"
        ))
    }
}

/// Parses one stream message into taps. Errors say which field was wrong, expected vs got.
pub fn parse_nimbus_message(buf: &[u8]) -> Result<NimbusImage, String> {
    if buf.len() < 32 {
        return Err(format!(
            "{} bytes, shorter than the 32-byte header start",
            buf.len()
        ));
    }
    let f = |i| header_f32(buf, i).unwrap_or(f32::NAN);
    let header_bytes = whole(f(1), "size", 32, buf.len() as u32)? as usize;
    let image_type = whole(f(2), "image type", 0, 255)?;
    let width = whole(f(3), "ROI width", 1, 4096)?;
    let height = whole(f(4), "ROI height", 1, 4096)?;
    let sequences = whole(f(7), "number of sequences", 1, 64)?;
    let in_header = |i: usize| (4 * i + 4 <= header_bytes).then(|| f(i));
    let header = NimbusHeader {
        version: f(0),
        header_bytes,
        image_type,
        width,
        height,
        sequences,
        fps: in_header(8),
        frame_counter: in_header(12)
            .filter(|c| c.is_finite() && *c >= 0.0)
            .map(|c| c as u32),
    };
    if image_type != IMAGE_TYPE_RAW {
        return Err(format!(
            "image type {image_type} (processed amplitude and distance), but the agent needs raw \
             taps (type 1), and asking for them failed (see the log): give the sensor's JSON-RPC \
             port as nimbus:HOST:PORT:RPC_PORT, or switch it to raw mode yourself \
             (NimbusClient.enaRawMode(True), or JSON-RPC setParameter on component \
             \"preprocessing\", ID 0, param [1])"
        ));
    }
    if sequences < 4 {
        return Err(format!(
            "{sequences} sequences, expected at least 4 (one per tap)"
        ));
    }
    let plane = width as usize * height as usize;
    let expected = sequences as usize * plane * 2;
    if buf.len() != expected {
        return Err(format!(
            "{} bytes, expected {expected} for {sequences} sequences of {width} x {height} u16 samples",
            buf.len()
        ));
    }
    let sample = |s: usize, p: usize| {
        let o = 2 * (s * plane + p);
        u16::from_le_bytes([buf[o], buf[o + 1]])
    };
    let covered = header_bytes.div_ceil(2);
    let mut clamped = 0;
    let taps = (0..plane)
        .map(|p| {
            if p < covered {
                return [NIMBUS_FULL_SCALE; 4];
            }
            std::array::from_fn(|s| {
                let v = sample(s, p);
                if v > NIMBUS_FULL_SCALE {
                    clamped += 1;
                    NIMBUS_FULL_SCALE
                } else {
                    v
                }
            })
        })
        .collect();
    Ok(NimbusImage {
        header,
        taps: TapFrame {
            width,
            height,
            full_scale: NIMBUS_FULL_SCALE,
            taps,
        },
        clamped,
    })
}

/// How long the JSON-RPC call that switches raw mode on may take.
const RPC_TIMEOUT: Duration = Duration::from_secs(2);

/// The JSON-RPC request that switches the sensor's stream to raw images (`NimbusClient.py`'s
/// `enaRawMode(True)`: parameter 0 of the `preprocessing` component set to 1).
pub const RAW_MODE_REQUEST: &str = r#"{"method":"setParameter","params":{"component":"preprocessing","ID":0,"param":[1]},"jsonrpc":"2.0","id":0}"#;

/// Asks the sensor's JSON-RPC service at `addr` (`HOST:PORT`) to stream raw images, as
/// `NimbusClient.py`'s `enaRawMode(True)` does. A sensor that cannot be asked (no such
/// service, an error reply) is logged and left as it is: its stream then says whether it is
/// raw, and processed images are refused with the reason.
pub async fn switch_to_raw_mode(addr: &str) {
    match tokio::time::timeout(RPC_TIMEOUT, post_raw_mode(addr)).await {
        Ok(Ok(reply)) => tracing::info!(rpc = addr, %reply, "sensor switched to raw mode"),
        Ok(Err(reason)) => {
            tracing::warn!(rpc = addr, %reason, "could not switch the sensor to raw mode")
        }
        Err(_) => tracing::warn!(
            rpc = addr,
            "could not switch the sensor to raw mode: no reply within 2 s"
        ),
    }
}

/// One HTTP/1.1 POST of [`RAW_MODE_REQUEST`] to `http://addr/jsonrpc`; the reply's
/// `result`, or why there is none.
async fn post_raw_mode(addr: &str) -> Result<String, String> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut tcp = tokio::net::TcpStream::connect(addr)
        .await
        .map_err(|e| format!("connecting: {e}"))?;
    let request = format!(
        "POST /jsonrpc HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{RAW_MODE_REQUEST}",
        RAW_MODE_REQUEST.len()
    );
    tcp.write_all(request.as_bytes())
        .await
        .map_err(|e| format!("sending: {e}"))?;
    let mut reply = Vec::new();
    tcp.take(64 << 10)
        .read_to_end(&mut reply)
        .await
        .map_err(|e| format!("reading the reply: {e}"))?;
    let text = String::from_utf8_lossy(&reply);
    let (head, body) = text
        .split_once("\r\n\r\n")
        .ok_or_else(|| "the reply has no HTTP header".to_string())?;
    let status = head.lines().next().unwrap_or_default();
    if status.split_whitespace().nth(1) != Some("200") {
        return Err(format!("the reply is {status:?}"));
    }
    let json: serde_json::Value =
        serde_json::from_str(body.trim()).map_err(|e| format!("the reply is not JSON-RPC: {e}"))?;
    if let Some(error) = json.get("error") {
        return Err(format!("the sensor answered with an error: {error}"));
    }
    json.get("result")
        .map(ToString::to_string)
        .ok_or_else(|| format!("the reply has no result: {json}"))
}

/// Frame times of a stream: from the sensor's frame counter and frame rate when the header
/// carries both (the sensor's own clock, free of the network's jitter), else from when the
/// image arrived; never going back.
#[derive(Debug, Clone)]
pub struct FrameClock {
    started: Instant,
    first_counter: Option<u32>,
    last_s: f64,
}

impl FrameClock {
    /// A clock whose time 0 is now.
    pub fn new() -> Self {
        Self {
            started: Instant::now(),
            first_counter: None,
            last_s: 0.0,
        }
    }

    /// The time of the scan's `index`-th image, seconds since the first.
    pub fn time_of(&mut self, index: u32, header: &NimbusHeader) -> f64 {
        let rate = header.fps.filter(|f| f.is_finite() && *f > 0.0);
        if index == 0 {
            self.started = Instant::now();
            self.first_counter = header.frame_counter.filter(|_| rate.is_some());
            self.last_s = 0.0;
            return 0.0;
        }
        let counted = match (self.first_counter, header.frame_counter, rate) {
            (Some(first), Some(c), Some(fps)) if c >= first => {
                Some(f64::from(c - first) / f64::from(fps))
            }
            _ => None,
        };
        // A counter that restarts (the sensor reconfigured) falls back to arrival times.
        let t = match counted {
            Some(t) if t >= self.last_s => t,
            _ => {
                self.first_counter = None;
                self.started.elapsed().as_secs_f64()
            }
        };
        self.last_s = t.max(self.last_s);
        self.last_s
    }
}

impl Default for FrameClock {
    fn default() -> Self {
        Self::new()
    }
}

type WsStream =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A connected Nimbus 3D.
pub struct NimbusSource {
    url: String,
    ws: WsStream,
    frames: u32,
    next: u32,
    messages: u64,
    clock: FrameClock,
    pending: Option<NimbusImage>,
    width: u32,
    height: u32,
}

impl NimbusSource {
    /// Connects to `url` and reads the first image, which gives the frame size. `frames`
    /// (default 120) is how many images make the scan.
    pub async fn connect(url: &str, frames: Option<u32>) -> Result<Self, SourceError> {
        let stream_err = |message: String| SourceError::Stream {
            url: url.into(),
            message,
        };
        let (ws, _) = tokio::time::timeout(
            Duration::from_secs(5),
            tokio_tungstenite::connect_async(url),
        )
        .await
        .map_err(|_| stream_err("no connection within 5 s".into()))?
        .map_err(|e| stream_err(format!("connecting: {e}")))?;
        let mut source = Self {
            url: url.into(),
            ws,
            frames: frames.unwrap_or(120).max(1),
            next: 0,
            messages: 0,
            clock: FrameClock::new(),
            pending: None,
            width: 0,
            height: 0,
        };
        let first = source
            .read_image()
            .await?
            .ok_or_else(|| stream_err("the stream closed before its first image".into()))?;
        source.width = first.taps.width;
        source.height = first.taps.height;
        source.pending = Some(first);
        Ok(source)
    }

    /// The sensor, with the stream's frame size.
    pub fn sensor(&self) -> SensorDescription {
        let mut spec = SensorSpec::nimbus_3d();
        // A region of interest smaller than the sensor is read as a centred crop: the focal
        // lengths stay, the principal point moves with the crop's corner.
        spec.intrinsics.cx -= (f64::from(spec.width) - f64::from(self.width)) / 2.0;
        spec.intrinsics.cy -= (f64::from(spec.height) - f64::from(self.height)) / 2.0;
        spec.width = self.width;
        spec.height = self.height;
        SensorDescription::of_spec(&spec)
    }

    /// Images in the scan.
    pub fn frame_count(&self) -> u32 {
        self.frames
    }

    async fn read_image(&mut self) -> Result<Option<NimbusImage>, SourceError> {
        loop {
            let msg = tokio::time::timeout(RECEIVE_TIMEOUT, self.ws.next())
                .await
                .map_err(|_| SourceError::Stream {
                    url: self.url.clone(),
                    message: format!("no image for {} s", RECEIVE_TIMEOUT.as_secs()),
                })?;
            let msg = match msg {
                None => return Ok(None),
                Some(Err(e)) => {
                    return Err(SourceError::Stream {
                        url: self.url.clone(),
                        message: e.to_string(),
                    });
                }
                Some(Ok(m)) => m,
            };
            match msg {
                Message::Binary(data) => {
                    let index = self.messages;
                    self.messages += 1;
                    let image =
                        parse_nimbus_message(&data).map_err(|message| SourceError::Message {
                            url: self.url.clone(),
                            message_index: index,
                            message,
                        })?;
                    if image.clamped > 0 {
                        tracing::warn!(
                            message = index,
                            clamped = image.clamped,
                            "samples above the 12-bit full scale were clamped to it"
                        );
                    }
                    return Ok(Some(image));
                }
                Message::Close(_) => return Ok(None),
                // Pings are answered by the websocket layer; text carries no image.
                _ => continue,
            }
        }
    }

    /// The next image as a frame, timed from the first.
    pub async fn next_frame(&mut self) -> Result<Option<CapturedFrame>, SourceError> {
        if self.next >= self.frames {
            return Ok(None);
        }
        let image = match self.pending.take() {
            Some(i) => i,
            None => self
                .read_image()
                .await?
                .ok_or_else(|| SourceError::Stream {
                    url: self.url.clone(),
                    message: format!(
                        "the stream closed after {} of {} images",
                        self.next, self.frames
                    ),
                })?,
        };
        if (image.taps.width, image.taps.height) != (self.width, self.height) {
            return Err(SourceError::Message {
                url: self.url.clone(),
                message_index: self.messages.saturating_sub(1),
                message: format!(
                    "{} x {} image, the stream started with {} x {}",
                    image.taps.width, image.taps.height, self.width, self.height
                ),
            });
        }
        let index = self.next;
        self.next += 1;
        Ok(Some(CapturedFrame {
            index,
            time_s: self.clock.time_of(index, &image.header),
            pose: None,
            taps: image.taps,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn message(width: u32, height: u32, image_type: f32, sequences: u32, value: u16) -> Vec<u8> {
        let plane = (width * height) as usize;
        let mut samples = vec![0u16; sequences as usize * plane];
        for (s, chunk) in samples.chunks_mut(plane).enumerate() {
            for (p, v) in chunk.iter_mut().enumerate() {
                *v = value + s as u16 * 10 + (p % 7) as u16;
            }
        }
        let mut buf: Vec<u8> = samples.iter().flat_map(|v| v.to_le_bytes()).collect();
        let header = [
            1.0f32,
            64.0,
            image_type,
            width as f32,
            height as f32,
            0.0,
            0.0,
            sequences as f32,
            30.0,
            41.5,
            0.0,
            0.0,
            17.0,
            0.0,
            0.0,
            0.0,
        ];
        for (i, h) in header.iter().enumerate() {
            buf[4 * i..4 * i + 4].copy_from_slice(&h.to_le_bytes());
        }
        buf
    }

    #[test]
    fn frame_times_follow_the_sensors_counter_and_never_go_back() {
        let header = |counter: Option<u32>, fps: Option<f32>| NimbusHeader {
            version: 1.0,
            header_bytes: 64,
            image_type: IMAGE_TYPE_RAW,
            width: 4,
            height: 4,
            sequences: 4,
            fps,
            frame_counter: counter,
        };
        let mut clock = FrameClock::new();
        assert_eq!(clock.time_of(0, &header(Some(100), Some(30.0))), 0.0);
        let t1 = clock.time_of(1, &header(Some(101), Some(30.0)));
        assert!((t1 - 1.0 / 30.0).abs() < 1e-9, "{t1}");
        // A dropped image shows as a gap in the counter.
        let t2 = clock.time_of(2, &header(Some(103), Some(30.0)));
        assert!((t2 - 0.1).abs() < 1e-9, "{t2}");
        // A counter that restarts falls back to arrival time, which is not before t2.
        let t3 = clock.time_of(3, &header(Some(0), Some(30.0)));
        assert!(t3 >= t2, "{t3} < {t2}");
        // Without a rate the counter says nothing: arrival times, from 0.
        let mut clock = FrameClock::new();
        assert_eq!(clock.time_of(0, &header(Some(5), None)), 0.0);
        let t = clock.time_of(1, &header(Some(6), None));
        assert!((0.0..1.0).contains(&t), "{t}");
    }

    #[test]
    fn raw_images_give_taps_and_the_header_pixels_are_marked_saturated() {
        let img = parse_nimbus_message(&message(40, 30, 1.0, 4, 1000)).expect("raw");
        assert_eq!(
            (img.header.width, img.header.height, img.header.sequences),
            (40, 30, 4)
        );
        assert_eq!(img.header.frame_counter, Some(17));
        assert_eq!(img.header.fps, Some(30.0));
        assert_eq!(img.taps.taps.len(), 1200);
        // 64 header bytes cover the first 32 samples of sequence 0.
        assert_eq!(img.taps.taps[31], [4095; 4]);
        let p = 45;
        assert_eq!(
            img.taps.taps[p],
            [1000 + 3, 1010 + 3, 1020 + 3, 1030 + 3],
            "pixel {p}: sequence s gives tap s"
        );
        assert_eq!(img.clamped, 0);
        let hot = parse_nimbus_message(&message(40, 30, 1.0, 4, 4090)).expect("hot");
        assert!(hot.clamped > 0 && hot.taps.taps.iter().all(|t| t.iter().all(|&v| v <= 4095)));
    }

    #[test]
    fn processed_short_and_odd_messages_are_refused_by_name() {
        let err = parse_nimbus_message(&message(40, 30, 6.0, 4, 0)).expect_err("processed");
        assert!(
            err.contains("image type 6") && err.contains("raw mode"),
            "{err}"
        );
        let mut short = message(40, 30, 1.0, 4, 0);
        short.truncate(short.len() - 2);
        let err = parse_nimbus_message(&short).expect_err("short");
        assert!(err.contains("expected 9600"), "{err}");
        let err = parse_nimbus_message(&message(40, 30, 1.0, 2, 0)).expect_err("two sequences");
        assert!(err.contains("2 sequences"), "{err}");
        let err = parse_nimbus_message(&[0u8; 10]).expect_err("tiny");
        assert!(err.contains("10 bytes"), "{err}");
        let mut bad_width = message(40, 30, 1.0, 4, 0);
        bad_width[12..16].copy_from_slice(&40.5f32.to_le_bytes());
        let err = parse_nimbus_message(&bad_width).expect_err("width");
        assert!(err.contains("ROI width is 40.5"), "{err}");
    }
}
