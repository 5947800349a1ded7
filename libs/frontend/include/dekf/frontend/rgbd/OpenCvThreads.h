/// \file OpenCvThreads.h
/// OpenCV's worker thread count, shared safely by the frontends of one process.
///
/// The count is process-wide, and cv::setNumThreads() while another thread is inside
/// cv::parallel_for_ crashes or hangs OpenCV 4.6's TBB backend (measured: a segfault within a
/// second of two threads doing so; dekf-experiment with two jobs hung in SURF's parallel_for_
/// after a second run's frontend had opened). So the count changes only while no other frontend
/// of the process is open.
#pragma once

namespace dekf::frontend
{
/// Held by an open frontend. Thread-safe.
class OpenCvThreadsLease
{
   public:
    OpenCvThreadsLease() = default;
    ~OpenCvThreadsLease() { release(); }
    OpenCvThreadsLease(const OpenCvThreadsLease&) = delete;
    OpenCvThreadsLease& operator=(const OpenCvThreadsLease&) = delete;

    /// Takes the lease (releasing it first if held) and asks for `threads` OpenCV workers
    /// (0 = whatever the count is). The count is changed only when no other lease is held;
    /// returns false when it differs from `threads` and another lease keeps it.
    bool acquire(int threads);
    /// Gives the lease back; nothing when it is not held.
    void release();

    /// Leases held in the process now.
    static int heldCount();

   private:
    bool held_ = false;
};

}  // namespace dekf::frontend
