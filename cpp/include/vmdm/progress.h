// A small progress bar for long loops, drawn on stderr:
//   prepare  [##########..........]  120/240 clips  14.2 clips/s  ETA 0:08
//   sample   [##..................]  4/50 steps  12.3 s/step  ETA 9:26      (below one item a second)
// On a terminal it redraws one line (at most 10 times a second); when stderr is not a terminal
// (logs, tests) it prints a plain line every 10% or 30 seconds instead, so logs stay short.
#pragma once
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <string>

namespace vmdm {

class ProgressBar {
public:
    ProgressBar(std::string label, long long total, std::string unit = "items", bool enabled = true)
        : label_(std::move(label)), unit_(std::move(unit)), total_(total), enabled_(enabled && total > 0),
          tty_(::isatty(STDERR_FILENO) == 1), start_(Clock::now()), last_draw_(start_) {}
    ~ProgressBar() { finish(); }
    ProgressBar(const ProgressBar&) = delete;
    ProgressBar& operator=(const ProgressBar&) = delete;

    void tick(long long n = 1) {
        done_ += n;
        if (!enabled_ || finished_) return;
        auto now = Clock::now();
        double since = seconds(last_draw_, now);
        if (tty_) {
            if (since >= 0.1 || done_ >= total_) draw(now);
        } else {
            long long tenth = (done_ * 10) / total_;
            if (tenth > last_tenth_ || since >= 30) {
                last_tenth_ = tenth;
                draw(now);
            }
        }
    }

    // Ends the line (called by the destructor too).
    void finish() {
        if (!enabled_ || finished_) return;
        finished_ = true;
        if (tty_ || last_drawn_ != done_) draw(Clock::now());  // a log already has the final line
        if (tty_) std::fputc('\n', stderr);
        std::fflush(stderr);
    }

    long long done() const { return done_; }
    double elapsed() const { return seconds(start_, Clock::now()); }

private:
    using Clock = std::chrono::steady_clock;
    static double seconds(Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double>(b - a).count(); }
    static std::string singular(const std::string& unit) {
        return unit.size() > 1 && unit.back() == 's' ? unit.substr(0, unit.size() - 1) : unit;
    }
    static std::string clock_string(double s) {
        long long t = static_cast<long long>(s + 0.5);
        char buf[32];
        if (t >= 3600) std::snprintf(buf, sizeof buf, "%lld:%02lld:%02lld", t / 3600, (t / 60) % 60, t % 60);
        else std::snprintf(buf, sizeof buf, "%lld:%02lld", t / 60, t % 60);
        return buf;
    }

    void draw(Clock::time_point now) {
        last_draw_ = now;
        last_drawn_ = done_;
        double el = seconds(start_, now);
        double rate = el > 0 ? done_ / el : 0;
        const int width = 24;
        int filled = static_cast<int>(width * (total_ > 0 ? static_cast<double>(done_) / total_ : 1.0));
        if (filled > width) filled = width;
        std::string bar(filled, '#');
        bar.append(width - filled, '.');
        std::string eta = rate > 0 && done_ < total_ ? "ETA " + clock_string((total_ - done_) / rate) : "in " + clock_string(el);
        // Slow work (a step of a large batch can take many seconds) reads better as seconds per item.
        char speed[48];
        if (rate >= 1 || done_ == 0) std::snprintf(speed, sizeof speed, "%.1f %s/s", rate, unit_.c_str());
        else std::snprintf(speed, sizeof speed, "%.1f s/%s", 1.0 / rate, singular(unit_).c_str());
        std::fprintf(stderr, "%s%s [%s] %lld/%lld %s  %s  %s%s", tty_ ? "\r" : "", label_.c_str(), bar.c_str(), done_, total_,
                     unit_.c_str(), speed, eta.c_str(), tty_ ? "\033[K" : "\n");
        std::fflush(stderr);
    }

    std::string label_, unit_;
    long long total_ = 0, done_ = 0, last_tenth_ = 0, last_drawn_ = -1;
    bool enabled_, tty_, finished_ = false;
    Clock::time_point start_, last_draw_;
};

}  // namespace vmdm
