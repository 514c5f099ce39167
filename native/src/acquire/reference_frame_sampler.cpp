#include "kagemusha/acquire/reference_frame_sampler.h"

#include <cmath>
#include <memory>
#include <string>

#include "libav_handles.h"
#include "kagemusha/util/errors.h"

namespace kagemusha {
using namespace libav;

bool for_each_reference_frame(const std::filesystem::path& video, const std::vector<int>& picks,
                              const std::function<void(size_t, const cv::Mat&)>& use,
                              const std::function<cv::Size(size_t)>& size_for) {
  if (picks.empty()) return true;
  AVFormatContext* raw_format = nullptr;
  if (avformat_open_input(&raw_format, video.string().c_str(), nullptr, nullptr) < 0) return false;
  std::unique_ptr<AVFormatContext, FormatCloser> format(raw_format);
  if (avformat_find_stream_info(format.get(), nullptr) < 0) return false;
  const int stream_index = av_find_best_stream(format.get(), AVMEDIA_TYPE_VIDEO, -1, -1, nullptr, 0);
  if (stream_index < 0) return false;
  const AVStream* stream = format->streams[stream_index];
  // OpenCV turns rotated video upright; this reader does not, so it declines.
  if (is_rotated(stream)) return false;
  const AVRational rate = stream->avg_frame_rate.num > 0 ? stream->avg_frame_rate : stream->r_frame_rate;
  if (rate.num <= 0 || rate.den <= 0) return false;
  const AVCodec* codec = avcodec_find_decoder(stream->codecpar->codec_id);
  if (!codec) return false;
  std::unique_ptr<AVCodecContext, CodecFreer> decoder(avcodec_alloc_context3(codec));
  if (!decoder || avcodec_parameters_to_context(decoder.get(), stream->codecpar) < 0) return false;
  decoder->thread_count = 0;  // one per core
  decoder->thread_type = FF_THREAD_FRAME | FF_THREAD_SLICE;
  decoder->skip_frame = AVDISCARD_NONREF;
  if (avcodec_open2(decoder.get(), codec, nullptr) < 0) return false;

  std::unique_ptr<AVPacket, PacketFreer> packet(av_packet_alloc());
  std::unique_ptr<AVFrame, FrameFreer> frame(av_frame_alloc());
  std::unique_ptr<SwsContext, ScaleFreer> scale;
  const int64_t start = stream->start_time == AV_NOPTS_VALUE ? 0 : stream->start_time;
  size_t next = 0;
  int64_t decoded = 0;  // frames seen, the fallback position when a frame has no timestamp

  // Hands over every frame the decoder has ready; false once all picks are served.
  auto drain = [&]() -> bool {
    for (;;) {
      const int got = avcodec_receive_frame(decoder.get(), frame.get());
      if (got == AVERROR(EAGAIN) || got == AVERROR_EOF) return next < picks.size();
      if (got < 0) throw VideoError("decoding '" + video.string() + "' failed while sampling frames");
      const int64_t pts = frame->best_effort_timestamp;
      const int64_t index = pts == AV_NOPTS_VALUE
                                ? decoded
                                : static_cast<int64_t>(std::llround(static_cast<double>(pts - start) *
                                                                    av_q2d(stream->time_base) * av_q2d(rate)));
      ++decoded;
      if (index < picks[next]) {
        av_frame_unref(frame.get());
        continue;
      }
      // One decoded frame may serve several picks closer together than the decodable frames.
      while (next < picks.size() && index >= picks[next]) {
        const cv::Size wanted = size_for ? size_for(next) : cv::Size();
        const cv::Size out = wanted.area() > 0 ? wanted : cv::Size(frame->width, frame->height);
        // At the frame's size, the same conversion as OpenCV's FFmpeg reader
        // (bicubic swscale to BGR24), so the pixels are the reader's.
        const bool same = out == cv::Size(frame->width, frame->height);
        scale.reset(sws_getCachedContext(scale.release(), frame->width, frame->height,
                                         static_cast<AVPixelFormat>(frame->format), out.width, out.height,
                                         AV_PIX_FMT_BGR24, same ? SWS_BICUBIC : SWS_AREA, nullptr, nullptr, nullptr));
        if (!scale) throw VideoError("cannot convert the frames of '" + video.string() + "' to BGR");
        // swscale's vector code may write a little past the end of a row: give
        // it an aligned stride with room to spare, and a spare row.
        const int stride = (out.width * 3 + 64 + 63) / 64 * 64;
        cv::Mat padded(out.height + 1, stride, CV_8U);
        uint8_t* planes[4] = {padded.data, nullptr, nullptr, nullptr};
        int strides[4] = {stride, 0, 0, 0};
        sws_scale(scale.get(), frame->data, frame->linesize, 0, frame->height, planes, strides);
        use(next++, cv::Mat(out, CV_8UC3, padded.data, static_cast<size_t>(stride)).clone());
      }
      av_frame_unref(frame.get());
      if (next >= picks.size()) return false;
    }
  };

  bool more = true;
  while (more && av_read_frame(format.get(), packet.get()) >= 0) {
    if (packet->stream_index == stream_index) {
      if (avcodec_send_packet(decoder.get(), packet.get()) < 0) {
        av_packet_unref(packet.get());
        throw VideoError("'" + video.string() + "' has a damaged frame near frame " + std::to_string(decoded));
      }
      more = drain();
    }
    av_packet_unref(packet.get());
  }
  if (more) {
    avcodec_send_packet(decoder.get(), nullptr);  // flush what the decoder still holds
    drain();
  }
  return true;
}

}  // namespace kagemusha
