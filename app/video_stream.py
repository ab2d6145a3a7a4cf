"""The H.264 RTP/UDP video stream QGroundControl plays ("UDP h.264 video stream", port 5600).

One job: take the frames the tracker sees, scale them to `[video]` width x height, encode them with
low-latency settings and send them as RTP (RFC 6184) to one ground station. It never slows the
follow loop: `offer()` (called from the pipeline thread) only puts the frame in a one-frame slot
and returns; the encoder thread takes the newest frame from that slot. A frame that arrives while
the previous one is still waiting replaces it (counted as dropped), so nothing queues up and the
video shows the newest picture. Frames beyond `video.fps` are skipped by capture time.

Encoding and packetisation are FFmpeg's, through PyAV: the `rtp` muxer does RFC 6184 (single NAL
units, STAP-A for the parameter sets, FU-A fragments up to `video.packet_size`, 90 kHz timestamps,
the marker bit on an access unit's last packet; checked packet by packet in tests/test_video_stream.py).
Encoders: `h264_v4l2m2m` (the Raspberry Pi 4's hardware encoder) when it opens, else `libx264`
with preset ultrafast + tune zerolatency (no B-frames, no lookahead), one thread. A keyframe every
`video.keyframe_interval` seconds carries SPS/PPS in-band: libx264 repeats them itself, and for an
encoder that keeps them out of band (FFmpeg's v4l2m2m does not repeat them) `ParameterSets` puts
the last ones seen before every keyframe, so a QGC that joins late shows a picture within a second.

Timestamps: RTP time is the frame's capture time on the pipeline clock (90 kHz), so the receiver
paces frames as the camera took them.

Measured on this project's x86 (Intel Xeon Skylake-SP, 2 cores): libx264 at 640x360, 15 fps,
ultrafast + zerolatency, 1 thread, 4.4 ms of CPU a frame with scaling and sending (6.5 % of one
core); README "QGroundControl" has the figures and the commands that produce them.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from app.config import VideoConfig
from app.errors import AppError
from app.threads import lower_priority
from drivers.camera_protocol import VideoStreamInfo
from drivers.frames import Frame

log = logging.getLogger(__name__)

#: RTP's clock for video (RFC 6184 section 8.2.1).
RTP_CLOCK_HZ = 90_000
#: Tried in this order for encoder = "auto".
AUTO_ENCODERS = ("h264_v4l2m2m", "libx264")
#: Capture-time jitter tolerated by the video.fps limit, as a share of a frame period: a frame up to
#: this early still goes (a 15 fps camera's jitter must not halve the stream), and a 30 fps camera
#: still gives 15 fps.
RATE_SLACK = 0.2
#: Consecutive encode/send failures after which the stream stops itself (the follow goes on).
MAX_FAILURES = 50


class VideoStreamError(AppError):
    """The stream could not start (no encoder, bad destination); the message names the config key."""


@dataclass(frozen=True, slots=True)
class VideoStats:
    """How the stream is doing since start(); `cpu_share` = encoder thread CPU time / wall time."""

    encoder: str = ""
    offered: int = 0  # frames handed to offer()
    skipped: int = 0  # beyond video.fps (by capture time)
    dropped: int = 0  # replaced in the slot before the encoder took them
    sent: int = 0  # frames encoded and sent
    failures: int = 0
    bytes_sent: int = 0
    encode_ms_median: float = math.nan  # scale + encode + packetise + send, per frame
    latency_ms_median: float = math.nan  # capture -> last packet sent
    cpu_share: float = math.nan
    running: bool = False


def stream_info(cfg: VideoConfig, hfov_deg: float = 0.0) -> VideoStreamInfo:
    """What the camera component advertises for this stream (VIDEO_STREAM_INFORMATION)."""
    return VideoStreamInfo(port=cfg.port, width=cfg.width, height=cfg.height, fps=cfg.fps,
                           bitrate=cfg.bitrate_kbps * 1000, hfov_deg=hfov_deg)


def rtp_url(cfg: VideoConfig) -> str:
    """FFmpeg's rtp:// URL for the destination, with the datagram size limit."""
    return f"rtp://{cfg.host}:{cfg.port}?pkt_size={cfg.packet_size}"


# ------------------------------------------------------------------------------------ H.264 bytes
def nal_units(data: bytes) -> list[bytes]:
    """Split an Annex B byte stream (00 00 01 / 00 00 00 01 start codes) into NAL units."""
    out: list[bytes] = []
    n = len(data)
    i = data.find(b"\x00\x00\x01")
    while 0 <= i < n:
        start = i + 3
        j = data.find(b"\x00\x00\x01", start)
        end = n if j < 0 else j
        nal = data[start:end]
        if j >= 0 and nal.endswith(b"\x00"):  # the next start code was 4 bytes long
            nal = nal[:-1]
        if nal:
            out.append(nal)
        i = j
    return out


def nal_type(nal: bytes) -> int:
    return nal[0] & 0x1F


class ParameterSets:
    """Keeps the newest SPS (7) and PPS (8) and puts them in front of keyframes that lack them.

    Sources: the encoder's extradata (Annex B, when it keeps them out of band) and every packet
    that carries them in-band. A receiver that joins mid-stream needs them to decode anything.
    """

    def __init__(self) -> None:
        self._sps: bytes | None = None
        self._pps: bytes | None = None

    def learn(self, data: bytes) -> None:
        for nal in nal_units(data):
            if nal_type(nal) == 7:
                self._sps = nal
            elif nal_type(nal) == 8:
                self._pps = nal

    def complete(self, data: bytes, keyframe: bool) -> bytes:
        """`data` with SPS/PPS in front when it is a keyframe without them (else unchanged)."""
        types = {nal_type(n) for n in nal_units(data)}
        if 7 in types or 8 in types:
            self.learn(data)
            return data
        if not keyframe or self._sps is None or self._pps is None:
            return data
        return b"\x00\x00\x00\x01" + self._sps + b"\x00\x00\x00\x01" + self._pps + data


# ------------------------------------------------------------------------------------ the encoder
class H264RtpEncoder:
    """One PyAV encoder + rtp muxer: `encode(image_bgr, t_capture)` sends one frame. Not thread-safe."""

    def __init__(self, cfg: VideoConfig, encoder: str, *, out_of_band_headers: bool = False) -> None:
        """`out_of_band_headers` makes libx264 keep SPS/PPS in extradata only, as FFmpeg's v4l2m2m does
        (a test uses it to check the parameter sets reach the wire anyway)."""
        import av

        self.cfg = cfg
        self.name = encoder
        self._container: Any = None
        self._t0: float | None = None
        self._last_pts = -1
        self._params = ParameterSets()
        self.bytes_sent = 0
        gop = max(1, int(round(cfg.fps * cfg.keyframe_interval)))
        if encoder == "libx264":
            options = {"preset": "ultrafast", "tune": "zerolatency", "threads": "1", "bf": "0", "g": str(gop),
                       "keyint_min": str(gop), "sc_threshold": "0"}
        else:  # h264_v4l2m2m: FFmpeg's generic options; it has no B-frames and no lookahead anyway
            options = {"bf": "0", "g": str(gop)}
        try:
            self._container = av.open(rtp_url(cfg), "w", format="rtp")
            stream = self._container.add_stream(encoder, rate=Fraction(cfg.fps).limit_denominator(1000),
                                                options=options)
            stream.width, stream.height, stream.pix_fmt = cfg.width, cfg.height, "yuv420p"
            stream.time_base = Fraction(1, RTP_CLOCK_HZ)
            cc = stream.codec_context
            cc.time_base = Fraction(1, RTP_CLOCK_HZ)
            cc.bit_rate = cfg.bitrate_kbps * 1000
            if out_of_band_headers:
                cc.flags |= av.codec.context.Flags.global_header
            cc.open()  # fail here (no /dev/video* m2m device, unknown codec), not on the first frame
        except Exception as exc:  # noqa: BLE001 - PyAV raises several kinds; the caller falls back or reports
            self.close()
            raise VideoStreamError(f"video.encoder: {encoder} does not open here: {exc}") from exc
        self._stream = stream
        self._params.learn(bytes(cc.extradata or b""))

    def encode(self, image: np.ndarray, t_capture: float) -> int:
        """Scale, encode and send one BGR frame; returns the bytes sent (0 while the encoder buffers)."""
        import av

        if self._t0 is None:
            self._t0 = t_capture
        pts = int(round((t_capture - self._t0) * RTP_CLOCK_HZ))
        pts = max(pts, self._last_pts + 1)  # strictly increasing, even if the clock stalls
        self._last_pts = pts
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="bgr24")
        frame = frame.reformat(width=self.cfg.width, height=self.cfg.height, format="yuv420p")
        frame.pts = pts
        frame.time_base = Fraction(1, RTP_CLOCK_HZ)
        sent = 0
        for packet in self._stream.encode(frame):
            sent += self._send(packet)
        return sent

    def _send(self, packet: Any) -> int:
        import av

        data = bytes(packet)
        fixed = self._params.complete(data, bool(packet.is_keyframe))
        if fixed is not data:
            out = av.Packet(fixed)
            out.pts, out.dts, out.time_base = packet.pts, packet.dts, packet.time_base
            out.is_keyframe = packet.is_keyframe
            packet = out
        packet.stream = self._stream
        self._container.mux(packet)
        self.bytes_sent += len(fixed)
        return len(fixed)

    def close(self) -> None:
        container, self._container = self._container, None
        if container is None:
            return
        try:
            container.close()
        except Exception as exc:  # noqa: BLE001 - closing a half-open muxer must not raise on shutdown
            log.debug("closing the rtp muxer: %s", exc)


def open_encoder(cfg: VideoConfig) -> H264RtpEncoder:
    """The configured encoder; for "auto" the first of AUTO_ENCODERS that opens (the fallback is logged)."""
    names = AUTO_ENCODERS if cfg.encoder == "auto" else (cfg.encoder,)
    errors: list[str] = []
    for name in names:
        try:
            enc = H264RtpEncoder(cfg, name)
        except VideoStreamError as exc:
            errors.append(str(exc))
            continue
        if errors:
            log.info("video: using %s (%s)", name, "; ".join(errors))
        return enc
    raise VideoStreamError("; ".join(errors))


# ------------------------------------------------------------------------------------ the thread
class VideoStream:
    """The encoder thread beside the follow loop, fed through a one-frame slot."""

    def __init__(self, cfg: VideoConfig, hfov_deg: float = 0.0) -> None:
        self.cfg = cfg
        self.hfov_deg = hfov_deg  # advertised in VIDEO_STREAM_INFORMATION (0 = unknown)
        self._cond = threading.Condition()
        self._slot: Frame | None = None
        self._stop = False
        self._thread: threading.Thread | None = None
        self._encoder: H264RtpEncoder | None = None
        self._next_due = -math.inf
        self._offered = self._skipped = self._dropped = self._sent = self._failures = 0
        self._encode_s: list[float] = []
        self._latency_s: list[float] = []
        self._cpu_s = 0.0
        self._sent_seqs: deque[int] = deque(maxlen=10_000)
        self._t_start = 0.0
        self._clock_now: Any = None

    @property
    def info(self) -> VideoStreamInfo:
        return stream_info(self.cfg, self.hfov_deg)

    def start(self, clock_now: Any = None) -> None:
        """Open the encoder (VideoStreamError if none opens) and start the thread.

        `clock_now` is the pipeline clock's `now` (capture times are on it); it is used only for the
        capture-to-sent latency statistic.
        """
        if self._thread is not None:
            raise VideoStreamError("video stream already started")
        if not self.cfg.host:
            raise VideoStreamError("video.host: no destination (the ground station's address)")
        self._encoder = open_encoder(self.cfg)
        self._clock_now = clock_now
        self._stop = False
        self._t_start = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="video-encoder", daemon=True)
        self._thread.start()
        log.info("video: H.264 %dx%d at %g fps, %d kbit/s via %s to %s:%d (RTP)", self.cfg.width, self.cfg.height,
                 self.cfg.fps, self.cfg.bitrate_kbps, self._encoder.name, self.cfg.host, self.cfg.port)

    def offer(self, frame: Frame | None) -> None:
        """Hand over the newest frame; never blocks beyond a lock. Any thread (the pipeline's)."""
        if frame is None:
            return
        with self._cond:
            self._offered += 1
            period = 1.0 / self.cfg.fps
            if frame.t_capture < self._next_due - RATE_SLACK * period:
                self._skipped += 1
                return
            # Due one period after this frame was due (not after it came), so jitter does not add up;
            # after a pause, no burst: at most one frame per period.
            if math.isfinite(self._next_due):
                self._next_due = max(self._next_due + period, frame.t_capture + 0.5 * period)
            else:
                self._next_due = frame.t_capture + period
            if self._slot is not None:
                self._dropped += 1
            self._slot = frame
            self._cond.notify()

    def sink(self, pipeline: Any) -> Any:
        """A pipeline record sink that offers the frame each cycle processed (pipeline.latest_frame)."""
        def offer_latest(record: Any) -> None:
            if record.seq is not None:
                self.offer(pipeline.latest_frame)
        return offer_latest

    def stop(self, timeout: float = 3.0) -> None:
        """Stop the thread (joined) and close the encoder and socket."""
        with self._cond:
            self._stop = True
            self._cond.notify()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                log.error("video encoder thread did not stop within %.1f s", timeout)
            self._thread = None
        if self._encoder is not None:
            self._encoder.close()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def sent_seqs(self) -> list[int]:
        """Sequence numbers of the frames sent (the newest 10000): which ones a receiver should show."""
        with self._cond:
            return list(self._sent_seqs)

    @property
    def stats(self) -> VideoStats:
        with self._cond:
            wall = time.monotonic() - self._t_start if self._t_start else 0.0
            return VideoStats(
                encoder=self._encoder.name if self._encoder else "",
                offered=self._offered, skipped=self._skipped, dropped=self._dropped, sent=self._sent,
                failures=self._failures, bytes_sent=self._encoder.bytes_sent if self._encoder else 0,
                encode_ms_median=float(np.median(self._encode_s) * 1e3) if self._encode_s else math.nan,
                latency_ms_median=float(np.median(self._latency_s) * 1e3) if self._latency_s else math.nan,
                cpu_share=self._cpu_s / wall if wall > 0 else math.nan,
                running=self.running,
            )

    def _run(self) -> None:
        lower_priority()  # the follow loop first (app/threads.py)
        encoder = self._encoder
        assert encoder is not None
        failures_in_a_row = 0
        while True:
            with self._cond:
                while self._slot is None and not self._stop:
                    self._cond.wait()
                frame, self._slot = self._slot, None
                if self._stop or frame is None:
                    return
            c0, t0 = time.thread_time(), time.perf_counter()
            try:
                encoder.encode(frame.image, frame.t_capture)
                failures_in_a_row = 0
                ok = True
            except Exception as exc:  # noqa: BLE001 - a bad frame or a send error must not end the follow
                failures_in_a_row += 1
                ok = False
                log.warning("video: frame %d not sent: %s", frame.seq, exc)
            t1 = time.perf_counter()
            latency = (self._clock_now() - frame.t_capture) if self._clock_now is not None else math.nan
            with self._cond:
                self._cpu_s += time.thread_time() - c0
                if ok:
                    self._sent += 1
                    self._sent_seqs.append(frame.seq)
                    self._encode_s.append(t1 - t0)
                    if math.isfinite(latency):
                        self._latency_s.append(latency)
                    del self._encode_s[:-1000], self._latency_s[:-1000]  # a rolling window
                else:
                    self._failures += 1
            if failures_in_a_row >= MAX_FAILURES:
                log.error("video: %d frames in a row failed; the stream stops (the follow goes on)", failures_in_a_row)
                return
