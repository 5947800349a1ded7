#include <dekf/core/Interrupt.h>

#include <atomic>
#include <csignal>

namespace dekf::core
{
namespace
{
std::atomic<int> g_signal{0};
static_assert(std::atomic<int>::is_always_lock_free, "used from a signal handler");

extern "C" void onInterrupt(int sig)
{
    int none = 0;
    if (!g_signal.compare_exchange_strong(none, sig))
    {
        // The second signal: the default action (termination), now.
        std::signal(sig, SIG_DFL);
        std::raise(sig);
    }
}
}  // namespace

void installInterruptHandlers()
{
    struct sigaction sa
    {
    };
    sa.sa_handler = onInterrupt;
    sigemptyset(&sa.sa_mask);
    sa.sa_flags = SA_RESTART;
    sigaction(SIGINT, &sa, nullptr);
    sigaction(SIGTERM, &sa, nullptr);
}

bool interruptRequested()
{
    return g_signal.load() != 0;
}
int interruptSignal()
{
    return g_signal.load();
}
const char* interruptSignalName()
{
    switch (g_signal.load())
    {
        case SIGINT:
            return "SIGINT";
        case SIGTERM:
            return "SIGTERM";
        case 0:
            return "no signal";
        default:
            return "a signal";
    }
}

}  // namespace dekf::core
