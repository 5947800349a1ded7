#include <dekf/core/Progress.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>

namespace dekf::core
{
bool Progress::enabledByEnvironment()
{
    const char* ci = std::getenv("CI");
    if (ci && *ci && std::string(ci) != "0" && std::string(ci) != "false") return false;
    return isatty(STDERR_FILENO) != 0;
}

Progress::Progress(std::string what, size_t total, std::string unit)
    : what_(std::move(what)),
      unit_(std::move(unit)),
      total_(total),
      enabled_(enabledByEnvironment()),
      start_(std::chrono::steady_clock::now()),
      last_(start_)
{
}

Progress::~Progress()
{
    finish();
}

void Progress::update(size_t done)
{
    if (!enabled_ || finished_) return;
    const auto now = std::chrono::steady_clock::now();
    if (now - last_ < std::chrono::milliseconds(250) && done != total_) return;
    last_ = now;
    const double el = std::chrono::duration<double>(now - start_).count();
    const double rate = el > 0 ? done / el : 0.0;
    if (total_ > 0)
    {
        const double left = rate > 0 ? (total_ - done) / rate : 0.0;
        std::fprintf(stderr, "\r%s: %zu/%zu %s (%.0f %%), %.1f %s/s, %.0f s left   ", what_.c_str(),
                     done, total_, unit_.c_str(), 100.0 * done / total_, rate, unit_.c_str(), left);
    }
    else
        std::fprintf(stderr, "\r%s: %zu %s, %.1f %s/s   ", what_.c_str(), done, unit_.c_str(), rate,
                     unit_.c_str());
    std::fflush(stderr);
    printed_ = true;
}

void Progress::update(size_t done, double fraction)
{
    if (!enabled_ || finished_) return;
    if (!(fraction > 0.0 && fraction <= 1.0)) return update(done);
    const auto now = std::chrono::steady_clock::now();
    if (now - last_ < std::chrono::milliseconds(250)) return;
    last_ = now;
    const double el = std::chrono::duration<double>(now - start_).count();
    const double rate = el > 0 ? done / el : 0.0;
    const double left = el * (1.0 - fraction) / fraction;
    std::fprintf(stderr, "\r%s: %zu %s (%.0f %% of input), %.1f %s/s, %.0f s left   ",
                 what_.c_str(), done, unit_.c_str(), 100.0 * fraction, rate, unit_.c_str(), left);
    std::fflush(stderr);
    printed_ = true;
}

void Progress::finish()
{
    if (!enabled_ || finished_) return;
    finished_ = true;
    if (printed_) std::fprintf(stderr, "\n");
}
}  // namespace dekf::core
