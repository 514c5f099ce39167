#include "kagemusha/acquire/decoded_frame_reader.h"

#include <algorithm>
#include <string>
#include <thread>

extern "C" {
#include <libavutil/pixdesc.h>
}

#include "kagemusha/util/errors.h"
#include "libav_handles.h"

namespace kagemusha {
using namespace libav;

struct DecodedFrame::Picture {
  Frame frame;
};

DecodedFrame::DecodedFrame() = default;
DecodedFrame::~DecodedFrame() = default;
DecodedFrame::DecodedFrame(const DecodedFrame&) = default;
DecodedFrame& DecodedFrame::operator=(const DecodedFrame&) = default;
DecodedFrame::DecodedFrame(DecodedFrame&&) noexcept = default;
DecodedFrame& DecodedFrame::operator=(DecodedFrame&&) noexcept = default;
DecodedFrame::DecodedFrame(std::shared_ptr<const Picture> picture) : picture_(std::move(picture)) {}

bool DecodedFrame::empty() const { return !picture_; }

cv::Size DecodedFrame::size() const {
  return picture_ ? cv::Size(picture_->frame->width, picture_->frame->height) : cv::Size();
}

namespace {

// Formats whose planes can be addressed pixel by pixel (not hardware frames,
// palettes or packed bitstreams).
bool addressable(AVPixelFormat format) {
  const AVPixFmtDescriptor* desc = av_pix_fmt_desc_get(format);
  return desc && desc->nb_components > 0 &&
         !(desc->flags & (AV_PIX_FMT_FLAG_HWACCEL | AV_PIX_FMT_FLAG_BITSTREAM | AV_PIX_FMT_FLAG_PAL));
}

// A BGR image of `size` in a buffer with a 64-byte aligned row stride and a
// spare row (swscale's vector code may write a little past a row's end); the
// image is the view without the spare parts. `reuse` is recycled when it is
// such a view of the same size that nothing else holds.
cv::Mat padded_bgr(cv::Size size, const cv::Mat& reuse) {
  const size_t stride = (static_cast<size_t>(size.width) * 3 + 64 + 63) / 64 * 64;
  if (!reuse.empty() && reuse.size() == size && reuse.type() == CV_8UC3 && reuse.step[0] == stride && reuse.u &&
      reuse.u->refcount == 1) {
    cv::Size whole;
    cv::Point offset;
    reuse.locateROI(whole, offset);
    if (offset == cv::Point() && whole.height == size.height + 1) return reuse;
  }
  cv::Mat buffer(size.height + 1, static_cast<int>(stride), CV_8U);
  return buffer(cv::Rect(0, 0, size.width * 3, size.height)).reshape(3);
}

void convert(SwsContext* scaler, const uint8_t* const planes[4], const int linesizes[4], int rows, cv::Mat& out) {
  uint8_t* dst[4] = {out.data, nullptr, nullptr, nullptr};
  int dst_strides[4] = {static_cast<int>(out.step[0]), 0, 0, 0};
  sws_scale(scaler, planes, linesizes, 0, rows, dst, dst_strides);
}

}  // namespace

struct BgrConverter::Scalers {
  Scale whole, region;
};

BgrConverter::BgrConverter() : scalers_(std::make_unique<Scalers>()) {}
BgrConverter::~BgrConverter() = default;

void BgrConverter::whole(const DecodedFrame& frame, cv::Size size, cv::Mat& out) {
  if (frame.empty()) throw InputError("no decoded frame to convert");
  const AVFrame* f = frame.picture()->frame.get();
  const bool same = size == cv::Size(f->width, f->height);
  // At the frame's size the conversion OpenCV's reader makes (bicubic
  // swscale to BGR24), so the pixels are the reader's.
  scalers_->whole.reset(sws_getCachedContext(scalers_->whole.release(), f->width, f->height,
                                             static_cast<AVPixelFormat>(f->format), size.width, size.height,
                                             AV_PIX_FMT_BGR24, same ? SWS_BICUBIC : SWS_AREA, nullptr, nullptr,
                                             nullptr));
  if (!scalers_->whole) throw VideoError("cannot convert decoded frames to BGR");
  cv::Mat target = padded_bgr(size, out);
  convert(scalers_->whole.get(), f->data, f->linesize, f->height, target);
  out = target;
}

cv::Mat BgrConverter::region(const DecodedFrame& frame, const cv::Rect& wanted) {
  if (frame.empty()) throw InputError("no decoded frame to convert");
  const AVFrame* f = frame.picture()->frame.get();
  const cv::Rect bounds(0, 0, f->width, f->height);
  if ((wanted & bounds) != wanted || wanted.empty())
    throw InputError("region outside the decoded frame");
  const auto format = static_cast<AVPixelFormat>(f->format);
  const AVPixFmtDescriptor* desc = av_pix_fmt_desc_get(format);
  // Widen the region to whole chroma samples and an even height, where
  // swscale's unscaled conversion is the same pixel for pixel as for the
  // whole frame.
  const int ax = 1 << desc->log2_chroma_w, ay = std::max(2, 1 << desc->log2_chroma_h);
  const int x0 = wanted.x / ax * ax, y0 = wanted.y / ay * ay;
  const int x1 = std::min(f->width, (wanted.br().x + ax - 1) / ax * ax);
  const int y1 = std::min(f->height, (wanted.br().y + ay - 1) / ay * ay);
  const uint8_t* planes[4] = {nullptr, nullptr, nullptr, nullptr};
  int linesizes[4] = {0, 0, 0, 0};
  for (int p = 0; p < 4 && f->data[p]; ++p) {
    int step = 0, shift_x = 0, shift_y = 0;
    for (int c = 0; c < desc->nb_components; ++c) {
      if (desc->comp[c].plane != p) continue;
      step = desc->comp[c].step;
      const bool chroma = !(desc->flags & AV_PIX_FMT_FLAG_RGB) && (c == 1 || c == 2);
      shift_x = chroma ? desc->log2_chroma_w : 0;
      shift_y = chroma ? desc->log2_chroma_h : 0;
      break;
    }
    planes[p] = f->data[p] + static_cast<ptrdiff_t>(y0 >> shift_y) * f->linesize[p] + (x0 >> shift_x) * step;
    linesizes[p] = f->linesize[p];
  }
  const cv::Size size(x1 - x0, y1 - y0);
  scalers_->region.reset(sws_getCachedContext(scalers_->region.release(), size.width, size.height, format, size.width,
                                              size.height, AV_PIX_FMT_BGR24, SWS_BICUBIC, nullptr, nullptr, nullptr));
  if (!scalers_->region) throw VideoError("cannot convert decoded frames to BGR");
  cv::Mat target = padded_bgr(size, cv::Mat());
  convert(scalers_->region.get(), planes, linesizes, size.height, target);
  return target(cv::Rect(wanted.x - x0, wanted.y - y0, wanted.width, wanted.height));
}

struct DecodedFrameReader::State {
  std::string path;
  Format format;
  Codec decoder;
  Packet packet;
  int stream_index = -1;
  const AVStream* stream = nullptr;
  AVRational rate{0, 1};
  int64_t start = 0;
  FrameRange range;
  bool flushed = false;
  int64_t decoded = 0;
  Frame pending;  // the first frame, decoded while opening

  int64_t index_of(const AVFrame* f) const {
    const int64_t pts = f->best_effort_timestamp;
    if (pts == AV_NOPTS_VALUE) return -1;
    return static_cast<int64_t>(
        std::llround(static_cast<double>(pts - start) * av_q2d(stream->time_base) * av_q2d(rate)));
  }

  // The next frame out of the decoder into `out`; false at the stream's end.
  bool decode(AVFrame* out) {
    for (;;) {
      const int got = avcodec_receive_frame(decoder.get(), out);
      if (got == 0) {
        ++decoded;
        return true;
      }
      if (got == AVERROR_EOF) return false;
      if (got != AVERROR(EAGAIN)) throw VideoError("decoding '" + path + "' failed near frame " + std::to_string(decoded));
      if (flushed) return false;
      for (;;) {
        if (av_read_frame(format.get(), packet.get()) < 0) {
          avcodec_send_packet(decoder.get(), nullptr);  // flush what the decoder still holds
          flushed = true;
          break;
        }
        const bool ours = packet->stream_index == stream_index;
        const int sent = ours ? avcodec_send_packet(decoder.get(), packet.get()) : 0;
        av_packet_unref(packet.get());
        if (sent < 0 && sent != AVERROR(EAGAIN))
          throw VideoError("'" + path + "' has a damaged frame near frame " + std::to_string(decoded));
        if (ours) break;
      }
    }
  }
};

DecodedFrameReader::DecodedFrameReader(std::unique_ptr<State> state) : state_(std::move(state)) {}
DecodedFrameReader::~DecodedFrameReader() = default;

std::unique_ptr<DecodedFrameReader> DecodedFrameReader::open(const std::filesystem::path& video, FrameRange range) {
  auto s = std::make_unique<State>();
  s->path = video.string();
  s->range = range;
  AVFormatContext* raw_format = nullptr;
  if (avformat_open_input(&raw_format, s->path.c_str(), nullptr, nullptr) < 0) return nullptr;
  s->format.reset(raw_format);
  if (avformat_find_stream_info(s->format.get(), nullptr) < 0) return nullptr;
  s->stream_index = av_find_best_stream(s->format.get(), AVMEDIA_TYPE_VIDEO, -1, -1, nullptr, 0);
  if (s->stream_index < 0) return nullptr;
  s->stream = s->format->streams[s->stream_index];
  if (is_rotated(s->stream)) return nullptr;
  s->rate = s->stream->avg_frame_rate.num > 0 ? s->stream->avg_frame_rate : s->stream->r_frame_rate;
  if (s->rate.num <= 0 || s->rate.den <= 0) return nullptr;
  s->start = s->stream->start_time == AV_NOPTS_VALUE ? 0 : s->stream->start_time;
  const AVCodec* codec = avcodec_find_decoder(s->stream->codecpar->codec_id);
  if (!codec) return nullptr;
  s->decoder.reset(avcodec_alloc_context3(codec));
  if (!s->decoder || avcodec_parameters_to_context(s->decoder.get(), s->stream->codecpar) < 0) return nullptr;
  // One decoding thread fewer than there are cores: this reader feeds a
  // pipeline whose other stages need a core of their own, and on 2 cores a
  // single decoding thread beats frame threading (fewer frames in flight,
  // fewer hand-offs): 5-8 % less time for the whole fast path on pose2sim.
  s->decoder->thread_count = std::max(1, static_cast<int>(std::thread::hardware_concurrency()) - 1);
  s->decoder->thread_type = FF_THREAD_FRAME | FF_THREAD_SLICE;
  if (avcodec_open2(s->decoder.get(), codec, nullptr) < 0) return nullptr;
  s->packet.reset(av_packet_alloc());
  s->pending.reset(av_frame_alloc());
  if (range.begin > 0) {
    const int64_t target = s->start + av_rescale_q(range.begin, av_inv_q(s->rate), s->stream->time_base);
    if (av_seek_frame(s->format.get(), s->stream_index, target, AVSEEK_FLAG_BACKWARD) < 0) return nullptr;
    avcodec_flush_buffers(s->decoder.get());
  }
  // Decode up to the range's first frame; decline unless it is exactly that
  // frame (what VideoSource would return), in a layout we can address.
  for (;;) {
    if (!s->decode(s->pending.get())) return nullptr;
    const int64_t index = s->index_of(s->pending.get());
    if (index < 0 && range.begin > 0) return nullptr;
    if (index < range.begin && index >= 0) {
      av_frame_unref(s->pending.get());
      continue;
    }
    if (index > range.begin) return nullptr;
    break;
  }
  if (!addressable(static_cast<AVPixelFormat>(s->pending->format))) return nullptr;
  return std::unique_ptr<DecodedFrameReader>(new DecodedFrameReader(std::move(s)));
}

bool DecodedFrameReader::next(DecodedFrame& frame) {
  if (read_ >= state_->range.size()) return false;
  auto picture = std::make_shared<DecodedFrame::Picture>();
  if (state_->pending) {
    picture->frame = std::move(state_->pending);
  } else {
    picture->frame.reset(av_frame_alloc());
    if (!state_->decode(picture->frame.get())) return false;
  }
  ++read_;
  frame = DecodedFrame(std::move(picture));
  return true;
}

}  // namespace kagemusha
