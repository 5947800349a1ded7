/// \file OpenCvThreads.cpp
#include "dekf/frontend/rgbd/OpenCvThreads.h"

#include <opencv2/core.hpp>

#include <mutex>

namespace dekf::frontend
{
namespace
{
std::mutex& leaseMutex()
{
    static std::mutex m;
    return m;
}
int held_leases = 0;  // guarded by leaseMutex()
}  // namespace

bool OpenCvThreadsLease::acquire(int threads)
{
    std::lock_guard<std::mutex> lock(leaseMutex());
    if (held_) --held_leases;
    held_ = true;
    ++held_leases;
    if (threads <= 0 || cv::getNumThreads() == threads) return true;
    if (held_leases > 1) return false;  // another open frontend may be inside parallel_for_
    cv::setNumThreads(threads);
    return true;
}

void OpenCvThreadsLease::release()
{
    std::lock_guard<std::mutex> lock(leaseMutex());
    if (!held_) return;
    held_ = false;
    --held_leases;
}

int OpenCvThreadsLease::heldCount()
{
    std::lock_guard<std::mutex> lock(leaseMutex());
    return held_leases;
}

}  // namespace dekf::frontend
