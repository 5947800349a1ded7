#pragma once
/// \file Progress.h
/// A one-line terminal progress report (done/total, rate, time left). Silent when stderr is not
/// a terminal or when the CI environment variable is set.

#include <chrono>
#include <string>
#include <utility>

namespace dekf::core
{
class Progress
{
   public:
    /// `total` = 0 when unknown.
    Progress(std::string what, size_t total, std::string unit = "frames");
    ~Progress();
    void update(size_t done);
    /// With an unknown total: `fraction` (0..1) of the input consumed gives the time left.
    void update(size_t done, double fraction);
    void finish();
    /// Replaces the text before the counts (e.g. a second count: "3/20 scenes").
    void setWhat(std::string what) { what_ = std::move(what); }
    static bool enabledByEnvironment();

   private:
    std::string what_, unit_;
    size_t total_;
    bool enabled_;
    bool finished_ = false;
    bool printed_ = false;
    std::chrono::steady_clock::time_point start_, last_;
};
}  // namespace dekf::core
