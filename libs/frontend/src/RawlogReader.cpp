#include <dekf/core/AllocationLimit.h>
#include <dekf/frontend/RawlogReader.h>
#include <fcntl.h>
#include <mrpt/obs/CActionCollection.h>
#include <mrpt/obs/CActionRobotMovement2D.h>
#include <mrpt/obs/CObservation.h>
#include <mrpt/obs/CObservation3DRangeScan.h>
#include <mrpt/obs/CObservationBearingRange.h>
#include <mrpt/obs/CObservationOdometry.h>
#include <mrpt/obs/CSensoryFrame.h>
#include <mrpt/rtti/CObject.h>
#include <mrpt/serialization/CArchive.h>
#include <mrpt/system/filesystem.h>
#include <poll.h>
#include <sys/wait.h>
#include <unistd.h>
#include <zlib.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <chrono>
#include <csetjmp>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <mutex>
#include <thread>

// Under AddressSanitizer (scripts/sanitize.sh), LeakSanitizer is told not to report what MRPT
// allocates while a record is decoded: after a fault inside MRPT (below) its half-built objects
// are leaked by design, and what it returns is owned by shared pointers.
#if defined(__SANITIZE_ADDRESS__)
#define DEKF_WITH_LSAN 1
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
#define DEKF_WITH_LSAN 1
#endif
#endif
#ifdef DEKF_WITH_LSAN
#include <sanitizer/lsan_interface.h>
#define DEKF_LSAN_DISABLE() __lsan_disable()
#define DEKF_LSAN_ENABLE() __lsan_enable()
#else
#define DEKF_LSAN_DISABLE()
#define DEKF_LSAN_ENABLE()
#endif

namespace dekf::frontend
{
namespace
{
// Recovery from a null-pointer read inside MRPT's deserialisers. Some corrupt records make
// them dereference a sub-object that was read as null (found by scripts/fuzz.sh: a 4 kB rawlog
// whose CActionRobotMovement2D crashed dekf-slam with SIGSEGV). While this thread decodes a
// record, a fault at an address in the first 64 KiB (a null pointer plus an offset) jumps back
// to the reader, which reports the record as corrupt and ends the input there (what MRPT left
// half-built is not trusted further). Any other fault goes to the previous handler, or kills
// the process as before.
thread_local sigjmp_buf* t_decoding = nullptr;
struct sigaction g_previous_segv
{
};
struct sigaction g_previous_bus
{
};

void onFault(int sig, siginfo_t* info, void* context)
{
    const auto address = reinterpret_cast<uintptr_t>(info->si_addr);
    if (t_decoding && address < 65536)
    {
        sigjmp_buf* jump = t_decoding;
        t_decoding = nullptr;
        siglongjmp(*jump, 1);
    }
    const struct sigaction& previous = sig == SIGSEGV ? g_previous_segv : g_previous_bus;
    if ((previous.sa_flags & SA_SIGINFO) && previous.sa_sigaction)
    {
        previous.sa_sigaction(sig, info, context);
        return;
    }
    if (!(previous.sa_flags & SA_SIGINFO) && previous.sa_handler != SIG_DFL &&
        previous.sa_handler != SIG_IGN)
    {
        previous.sa_handler(sig);
        return;
    }
    // The default action: returning repeats the faulting access, which now kills the process.
    std::signal(sig, SIG_DFL);
}

void installFaultHandler()
{
    static std::once_flag once;
    std::call_once(once,
                   []
                   {
                       struct sigaction sa
                       {
                       };
                       sa.sa_sigaction = onFault;
                       sa.sa_flags = SA_SIGINFO;
                       sigemptyset(&sa.sa_mask);
                       ::sigaction(SIGSEGV, &sa, &g_previous_segv);
                       ::sigaction(SIGBUS, &sa, &g_previous_bus);
                   });
}

/// The file through zlib (plain files read as they are), so that the progress is the share of
/// the compressed file read (gzoffset) and a corrupt compressed stream is told from its end.
class GzFileStream : public mrpt::io::CStream
{
   public:
    explicit GzFileStream(const std::string& path) : path_(path)
    {
        fd_ = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
        if (fd_ < 0) return;
        f_ = gzdopen(fd_, "rb");
        if (!f_)
        {
            ::close(fd_);
            fd_ = -1;
            return;
        }
        gzbuffer(f_, 1 << 14);  // small: zlib drops the output of a failing fetch
    }
    /// In a forked child: the file through a descriptor of its own at the same offset, so that
    /// the child's reads do not move the parent's (a forked descriptor shares its offset).
    bool detachFromParent()
    {
        const off_t pos = ::lseek(fd_, 0, SEEK_CUR);
        const int nfd = ::open(path_.c_str(), O_RDONLY | O_CLOEXEC);
        if (pos < 0 || nfd < 0 || ::lseek(nfd, pos, SEEK_SET) != pos) return false;
        const bool ok = ::dup2(nfd, fd_) == fd_;
        ::close(nfd);
        return ok;
    }
    ~GzFileStream() override
    {
        if (f_) gzclose(f_);
    }
    GzFileStream(const GzFileStream&) = delete;
    GzFileStream& operator=(const GzFileStream&) = delete;

    bool isOpen() const { return f_ != nullptr; }
    /// The file is read as it is (not gz-compressed).
    bool plain() const { return f_ != nullptr && gzdirect(f_) == 1; }
    size_t Read(void* buf, size_t n) override
    {
        if (!f_ || !error_.empty()) return 0;
        auto* out = static_cast<unsigned char*>(buf);
        size_t got = 0;
        while (got < n)
        {
            const unsigned chunk = static_cast<unsigned>(std::min<size_t>(n - got, 1u << 30));
            const int r = gzread(f_, out + got, chunk);
            if (r < 0)
            {
                int code = 0;
                const char* msg = gzerror(f_, &code);
                error_ = msg && *msg ? msg : "zlib error " + std::to_string(code);
                break;
            }
            if (r == 0) break;
            got += static_cast<size_t>(r);
        }
        return got;
    }
    size_t Write(const void*, size_t) override { return 0; }
    uint64_t Seek(int64_t, CStream::TSeekOrigin) override { return 0; }
    uint64_t getTotalBytesCount() const override { return 0; }
    uint64_t getPosition() const override { return f_ ? static_cast<uint64_t>(gztell(f_)) : 0; }
    /// Bytes of the file (compressed) consumed so far.
    uint64_t fileOffset() const { return f_ ? static_cast<uint64_t>(gzoffset(f_)) : 0; }
    /// Why reading stopped before the end of the data ("" when it did not).
    const std::string& error() const { return error_; }

   private:
    std::string path_;
    int fd_ = -1;  ///< owned by f_ (gzclose closes it)
    gzFile f_ = nullptr;
    std::string error_;
};

/// Rawlog records are action collections, sensory frames or observations.
bool isRecordClass(const mrpt::rtti::TRuntimeClassId* c)
{
    return c != nullptr && (c->derivedFrom(CLASS_ID(mrpt::obs::CObservation)) ||
                            c->derivedFrom(CLASS_ID(mrpt::obs::CSensoryFrame)) ||
                            c->derivedFrom(CLASS_ID(mrpt::obs::CActionCollection)));
}

/// The message of an exception text. MRPT's carry a banner, "Message: ...", a location and a
/// backtrace, nested for a rethrown one: keep the innermost message (else the first line).
std::string messageLine(const std::string& text)
{
    std::string best;
    for (size_t m = text.find("Message:"); m != std::string::npos; m = text.find("Message:", m + 8))
    {
        std::string line = text.substr(m + 8, text.find('\n', m) - (m + 8));
        line.erase(0, line.find_first_not_of(' '));
        if (!line.empty()) best = line;
    }
    if (best.empty()) best = text.substr(0, text.find('\n'));
    // A corrupt record's text may quote its bytes: printable ASCII only (summary.json is UTF-8).
    std::string out;
    for (const char c : best)
    {
        const auto u = static_cast<unsigned char>(c);
        if (u >= 0x20 && u < 0x7F)
            out += c;
        else
        {
            char b[8];
            std::snprintf(b, sizeof(b), "\\x%02X", u);
            out += b;
        }
    }
    return out;
}
}  // namespace

/// Serves the file's bytes with a push-back buffer in front, and keeps the bytes of the record
/// being read: after a bad record, reading starts again one byte after the record's first
/// byte without seeking (a gz stream cannot seek back).
class RawlogReader::ReplayStream : public mrpt::io::CStream
{
   public:
    explicit ReplayStream(GzFileStream& s) : s_(s) {}
    size_t Read(void* buf, size_t n) override
    {
        auto* out = static_cast<uint8_t*>(buf);
        size_t got = std::min(n, pending_.size() - head_);
        if (got) std::memcpy(out, pending_.data() + head_, got);
        head_ += got;
        if (head_ == pending_.size()) pending_.clear(), head_ = 0;
        if (got < n) got += s_.Read(out + got, n - got);
        record_.insert(record_.end(), out, out + got);
        offset_ += got;
        return got;
    }
    size_t Write(const void*, size_t) override { return 0; }
    uint64_t Seek(int64_t, CStream::TSeekOrigin) override { return 0; }
    uint64_t getTotalBytesCount() const override { return 0; }
    uint64_t getPosition() const override { return offset_; }

    /// Starts a record: the bytes of the last one are forgotten.
    void mark() { record_.clear(); }
    size_t bytesSinceMark() const { return record_.size(); }
    /// Puts the bytes read since mark(), but the first, back in front of the stream.
    void rewindAfterFirst()
    {
        if (record_.empty()) return;
        std::vector<uint8_t> p(record_.begin() + 1, record_.end());
        p.insert(p.end(), pending_.begin() + static_cast<std::ptrdiff_t>(head_), pending_.end());
        offset_ -= record_.size() - 1;
        pending_.swap(p);
        head_ = 0;
        record_.clear();
    }
    /// Makes `n` bytes available to peek() (fewer at the end); returns how many there are.
    size_t fill(size_t n)
    {
        while (pending_.size() - head_ < n)
        {
            if (head_ > 0)
            {
                pending_.erase(pending_.begin(),
                               pending_.begin() + static_cast<std::ptrdiff_t>(head_));
                head_ = 0;
            }
            const size_t old = pending_.size();
            const size_t want = std::max<size_t>(n - old, size_t{1} << 16);
            pending_.resize(old + want);
            const size_t r = s_.Read(pending_.data() + old, want);
            pending_.resize(old + r);
            if (r == 0) break;
        }
        return pending_.size() - head_;
    }
    const uint8_t* peek() const { return pending_.data() + head_; }
    /// Drops `n` <= fill(n) bytes.
    void skip(size_t n)
    {
        head_ += n;
        offset_ += n;
    }
    /// Offset of the next byte in the uncompressed stream.
    uint64_t offset() const { return offset_; }

   private:
    GzFileStream& s_;
    std::vector<uint8_t> pending_;
    size_t head_ = 0;
    std::vector<uint8_t> record_;
    uint64_t offset_ = 0;
};

RawlogReader::~RawlogReader()
{
    reapChildren(true);
}

RawlogReader::RawlogReader(const std::string& path, bool strict) : path_(path), strict_(strict)
{
    if (!mrpt::system::fileExists(path)) throw RawlogError("rawlog '" + path + "' does not exist");
    auto gz = std::make_unique<GzFileStream>(path);
    if (!gz->isOpen()) throw RawlogError("cannot open rawlog '" + path + "'");
    size_ = mrpt::system::getFileSize(path);
    file_ = std::move(gz);
    replay_ = std::make_unique<ReplayStream>(static_cast<GzFileStream&>(*file_));
}

std::string RawlogReader::where() const
{
    return path_ + " record " + std::to_string(record());
}

double RawlogReader::fractionRead()
{
    if (size_ == 0) return 1.0;
    const auto off = static_cast<const GzFileStream&>(*file_).fileOffset();
    return std::min(1.0, static_cast<double>(off) / static_cast<double>(size_));
}

std::vector<core::InputDamage> RawlogReader::damage() const
{
    std::lock_guard<std::mutex> lk(damage_mutex_);
    return damage_;
}

namespace
{
/// MRPT reads a serialised bool as one raw byte, so a corrupt record can leave any byte in a
/// bool member, and using such a bool is undefined behaviour (found by fuzz_rawlog: byte 18 in
/// CActionRobotMovement2D::hasEncodersInfo). The byte is read as a byte; neither 0 nor 1 makes
/// the record corrupt, naming the member.
void checkFlag(const bool& flag, const char* name)
{
    static_assert(sizeof(bool) == 1, "a bool is one byte");
    unsigned char byte = 0;
    std::memcpy(&byte, &flag, 1);
    if (byte > 1)
        throw RawlogError("corrupt record (" + std::string(name) + " holds the byte " +
                          std::to_string(byte) + ", not a bool)");
}

/// The bool members that dekf's frontends read, in the classes they read, inside a sensory
/// frame or an action collection too.
void checkFlags(const mrpt::serialization::CSerializable& obj)
{
    using namespace mrpt::obs;
    if (const auto* sf = dynamic_cast<const CSensoryFrame*>(&obj))
    {
        for (const auto& o : *sf)
            if (o) checkFlags(*o);
    }
    else if (const auto* acts = dynamic_cast<const CActionCollection*>(&obj))
    {
        for (size_t i = 0; i < acts->size(); ++i) checkFlags(acts->get(i));
    }
    else if (const auto* mv = dynamic_cast<const CActionRobotMovement2D*>(&obj))
    {
        checkFlag(mv->hasEncodersInfo, "CActionRobotMovement2D.hasEncodersInfo");
        checkFlag(mv->hasVelocities, "CActionRobotMovement2D.hasVelocities");
    }
    else if (const auto* od = dynamic_cast<const CObservationOdometry*>(&obj))
    {
        checkFlag(od->hasEncodersInfo, "CObservationOdometry.hasEncodersInfo");
        checkFlag(od->hasVelocities, "CObservationOdometry.hasVelocities");
    }
    else if (const auto* br = dynamic_cast<const CObservationBearingRange*>(&obj))
    {
        checkFlag(br->validCovariances, "CObservationBearingRange.validCovariances");
    }
    else if (const auto* scan = dynamic_cast<const CObservation3DRangeScan*>(&obj))
    {
        checkFlag(scan->hasPoints3D, "CObservation3DRangeScan.hasPoints3D");
        checkFlag(scan->hasRangeImage, "CObservation3DRangeScan.hasRangeImage");
        checkFlag(scan->range_is_depth, "CObservation3DRangeScan.range_is_depth");
        checkFlag(scan->hasIntensityImage, "CObservation3DRangeScan.hasIntensityImage");
        checkFlag(scan->hasConfidenceImage, "CObservation3DRangeScan.hasConfidenceImage");
    }
}
}  // namespace

mrpt::serialization::CSerializable::Ptr RawlogReader::readOne()
{
    replay_->mark();
    const size_t refused_before = core::allocationsRefused();
    try
    {
        mrpt::serialization::CSerializable::Ptr obj;
        {
            installFaultHandler();
            const size_t cap = allocationCap();
            const core::AllocationLimitState before = core::allocationLimitState();
            sigjmp_buf jump;
            if (sigsetjmp(jump, 1) != 0)
            {
                // Back from onFault: the destructors between were skipped (MRPT's half-built
                // objects leak); the allocation caps are put back by hand.
                core::restoreAllocationLimitState(before);
                DEKF_LSAN_ENABLE();
                decoder_faulted_ = true;
                throw RawlogError(
                    "corrupt record (MRPT's deserialiser read through a null pointer on it)");
            }
            const core::ScopedAllocationLimit limit(cap, kTotalFactor * cap);
            t_decoding = &jump;
            DEKF_LSAN_DISABLE();
            try
            {
                obj = mrpt::serialization::archiveFrom(*replay_).ReadObject();
            }
            catch (...)
            {
                t_decoding = nullptr;
                DEKF_LSAN_ENABLE();
                throw;
            }
            t_decoding = nullptr;
            DEKF_LSAN_ENABLE();
        }
        // A record of another class is the frontend's to report (it names what it expects).
        if (!obj) throw RawlogError("empty (null) object in rawlog");
        checkFlags(*obj);
        return obj;
    }
    catch (const RawlogError&)
    {
        throw;
    }
    catch (const mrpt::serialization::CExceptionEOF&)
    {
        if (replay_->bytesSinceMark() == 0 && gzError().empty()) return nullptr;  // clean end
        throw RawlogError(endText());
    }
    catch (const std::exception& e)
    {
        // MRPT raises a plain exception, not CExceptionEOF, at an end inside an object.
        if (!gzError().empty() || replay_->fill(1) == 0) throw RawlogError(endText());
        if (core::allocationsRefused() != refused_before)
            throw RawlogError(
                "corrupt record (a field asks for " +
                std::to_string(core::lastRefusedAllocation()) + " bytes, above the limit of " +
                std::to_string(allocationCap()) + " bytes for one field or " +
                std::to_string(kTotalFactor * allocationCap()) + " for the whole record)");
        throw RawlogError("corrupt record (" + messageLine(e.what()) + ")");
    }
}

size_t RawlogReader::allocationCap() const
{
    // A plain file: no field can hold more than the bytes left, times what decoding may expand
    // them by (a JPEG image inflates about 10-20x); a gz file's uncompressed size is unknown.
    const auto& gz = static_cast<const GzFileStream&>(*file_);
    if (!gz.plain()) return kMaxAllocationBytes;
    const uint64_t left = size_ > replay_->offset() ? size_ - replay_->offset() : 0;
    return static_cast<size_t>(std::min<uint64_t>(
        kMaxAllocationBytes, std::max<uint64_t>(kMinAllocationCapBytes, kExpansion * left)));
}

const std::string& RawlogReader::gzError() const
{
    return static_cast<const GzFileStream&>(*file_).error();
}

std::string RawlogReader::endText() const
{
    if (!gzError().empty())
        return "the compressed data cannot be read beyond here (zlib: " + gzError() + ")";
    return "truncated (file ends inside the record)";
}

RawlogReader::Trial RawlogReader::tryInChildProcess(uint64_t& charged)
{
    // A candidate is bytes of unknown origin: garbage that looks like a record header reaches
    // code paths of MRPT's deserialisers that crash on it (measured: a null sub-object in
    // CActionRobotMovement2D::serializeFrom after a flipped gz stream). Decode it first in a
    // forked copy of this process; only what decodes there is decoded here (same bytes, same
    // result), so a candidate that fails costs one decoding, not two.
    // The copy writes its verdict into a pipe and exits; the verdict is read as soon as it is
    // there, and the copy is reaped later (its exit, the teardown of a copied address space,
    // overlaps what this process does next). A copy that dies without a verdict closes the pipe.
    charged = 0;
    reapChildren(false);
    int fds[2];
    if (::pipe2(fds, O_CLOEXEC) != 0) return Trial::Unknown;  // decode here, as strict reading
    std::fflush(nullptr);
    const pid_t pid = ::fork();
    if (pid < 0)
    {
        ::close(fds[0]);
        ::close(fds[1]);
        return Trial::Unknown;
    }
    if (pid == 0)
    {
        ::close(fds[0]);
        // The verdict: a code, then what the decoding allocated (one write, atomic on a pipe).
        char verdict[1 + sizeof(uint64_t)] = {'u'};  // could not reopen the file
        const size_t charged_before = core::chargedBytes();
        if (static_cast<GzFileStream&>(*file_).detachFromParent())
        {
            const size_t refused_before = core::allocationsRefused();
            try
            {
                (void)readOne();  // an object or a clean end: the parent decodes the same
                verdict[0] = 'd';
            }
            catch (...)
            {
                verdict[0] = core::allocationsRefused() != refused_before ? 'c' : 'f';
            }
        }
        const uint64_t used = core::chargedBytes() - charged_before;
        std::memcpy(verdict + 1, &used, sizeof used);
        const ssize_t written = ::write(fds[1], verdict, sizeof verdict);
        ::_exit(written == static_cast<ssize_t>(sizeof verdict) ? 0 : 1);
    }
    ::close(fds[1]);
    const auto deadline =
        std::chrono::steady_clock::now() + std::chrono::seconds(kCandidateTimeoutS);
    char verdict[1 + sizeof(uint64_t)] = {0};
    ssize_t got = -1;
    for (;;)
    {
        const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
                              deadline - std::chrono::steady_clock::now())
                              .count();
        pollfd pfd{fds[0], POLLIN, 0};
        const int ready = left > 0 ? ::poll(&pfd, 1, static_cast<int>(left)) : 0;
        if (ready < 0 && errno == EINTR) continue;  // a signal (SIGINT is the caller's to see)
        if (ready > 0)
        {
            do got = ::read(fds[0], verdict, sizeof verdict);
            while (got < 0 && errno == EINTR);
        }
        break;  // a verdict, a copy that died (end of file, got = 0), or the deadline
    }
    ::close(fds[0]);
    if (got != static_cast<ssize_t>(sizeof verdict))
    {
        if (got < 0) ::kill(pid, SIGKILL);  // no end within kCandidateTimeoutS
        int status = 0;
        while (::waitpid(pid, &status, 0) < 0 && errno == EINTR)
        {
        }
        return Trial::Crashes;
    }
    children_.push_back(pid);
    std::memcpy(&charged, verdict + 1, sizeof charged);
    switch (verdict[0])
    {
        case 'd':
            return Trial::Decodes;
        case 'f':
            return Trial::Fails;
        case 'c':
            return Trial::FailsByCap;
        default:
            return Trial::Unknown;
    }
}

void RawlogReader::reapChildren(bool wait)
{
    // Copies that gave their verdict: their exit is all that is left (a blocking wait ends).
    size_t kept = 0;
    for (const pid_t pid : children_)
    {
        int status = 0;
        pid_t r;
        do r = ::waitpid(pid, &status, wait ? 0 : WNOHANG);
        while (r < 0 && errno == EINTR);
        if (r == 0) children_[kept++] = pid;  // still exiting
    }
    children_.resize(kept);
}

mrpt::serialization::CSerializable::Ptr RawlogReader::resynchronise(core::InputDamage& d)
{
    replay_->rewindAfterFirst();
    ReplayStream& r = *replay_;
    size_t tried = 0, over_cap = 0;
    uint64_t place_charged = 0;  // what the candidates' decoding allocated, in their copies
    for (;;)
    {
        // A candidate start: the length byte of a class name (| 0x80), then that many bytes
        // naming a registered rawlog record class.
        if (r.fill(1) == 0) return nullptr;
        const uint8_t b = r.peek()[0];
        const size_t len = b & 0x7F;
        bool candidate = false;
        if ((b & 0x80) && len >= 2 && len <= 120 && r.fill(1 + len) >= 1 + len)
        {
            const auto* p = reinterpret_cast<const char*>(r.peek() + 1);
            candidate = std::all_of(
                p, p + len,
                [](char c)
                { return std::isalnum(static_cast<unsigned char>(c)) || c == ':' || c == '_'; });
            if (candidate)
                candidate = isRecordClass(mrpt::rtti::findRegisteredClass(std::string(p, len)));
        }
        if (!candidate)
        {
            r.skip(1);
            continue;
        }
        const uint64_t at = r.offset();
        if (++tried > kMaxCandidates)
        {
            d.what += "; no record found in " + std::to_string(kMaxCandidates) +
                      " places that look like one (garbage, e.g. a broken gz stream decoded on)";
            return nullptr;
        }
        uint64_t charged = 0;
        const Trial trial = tryInChildProcess(charged);
        place_charged += charged;
        if (trial != Trial::Decodes && place_charged > kMaxCandidateBytes)
        {
            d.what += "; no record found: the places that look like one allocated " +
                      std::to_string(place_charged >> 20) + " MiB in all while decoded, above " +
                      std::to_string(kMaxCandidateBytes >> 20) +
                      " MiB for one bad place (garbage, e.g. a broken gz stream decoded on)";
            return nullptr;
        }
        if (trial == Trial::FailsByCap && ++over_cap > kMaxCandidatesOverCap)
        {
            d.what += "; no record found: " + std::to_string(kMaxCandidatesOverCap) +
                      " places that look like one ask for more memory than a record may take "
                      "(garbage, e.g. a broken gz stream decoded on)";
            return nullptr;
        }
        if (trial == Trial::Crashes || trial == Trial::Fails || trial == Trial::FailsByCap)
        {
            // MRPT crashes, hangs or fails decoding it: not a record start.
            r.skip(1);
            continue;
        }
        try
        {
            if (auto obj = readOne())
            {
                d.resynchronised = true;
                d.bytes_skipped = at - d.byte_offset;
                return obj;
            }
            return nullptr;
        }
        catch (const RawlogError&)
        {
            r.rewindAfterFirst();  // not a record start after all: go on one byte later
        }
    }
}

mrpt::serialization::CSerializable::Ptr RawlogReader::next()
{
    if (ended_) return nullptr;
    const size_t rec = record_++;
    const uint64_t start = replay_->offset();
    try
    {
        auto obj = readOne();
        if (!obj) --record_;
        return obj;
    }
    catch (const RawlogError& e)
    {
        const std::string what = e.what();
        if (strict_) throw RawlogError(path_ + " record " + std::to_string(rec) + ": " + what);
        core::InputDamage d;
        d.file = path_;
        d.record = rec;
        d.byte_offset = start;
        d.what = what;
        // After a fault inside MRPT nothing more is decoded in this process.
        auto obj = decoder_faulted_ ? nullptr : resynchronise(d);
        if (decoder_faulted_) d.what += "; the input ends here (nothing is decoded after a fault)";
        if (!obj)
        {
            d.bytes_skipped = replay_->offset() - start;
            if (!gzError().empty() && d.what.find("zlib") == std::string::npos)
                d.what += "; nothing readable after it, and then " + endText();
            ended_ = true;
            // Nothing readable at all: there is no good part to keep.
            if (rec == 0)
                throw RawlogError(path_ + " record 0: " + what +
                                  "; no readable record in the whole file");
        }
        else
            ++record_;  // the bad part counts as one record, the object read is the next
        {
            std::lock_guard<std::mutex> lk(damage_mutex_);
            damage_.push_back(d);
        }
        return obj;
    }
}

}  // namespace dekf::frontend
