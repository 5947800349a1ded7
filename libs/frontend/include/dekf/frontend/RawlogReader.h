#pragma once
/// \file RawlogReader.h
/// Streams the objects of an MRPT rawlog (gz-compressed or plain) one record at a time, so that
/// an error names the file and the record index, and a truncated file ends with a clear error.
///
/// Bad records. Strict, a corrupt or truncated record throws. Otherwise (recover) the reader
/// resynchronises: every MRPT object starts with its class name's length (| 0x80) and the name
/// itself, so it looks for the next byte from which a rawlog object (action collection, sensory
/// frame, observation) reads whole, and goes on there. The records it skipped and a truncated
/// end are listed in damage(); a file without one readable record still throws.

#include <dekf/core/Stages.h>
#include <mrpt/io/CStream.h>
#include <mrpt/serialization/CSerializable.h>
#include <sys/types.h>

#include <memory>
#include <mutex>
#include <stdexcept>
#include <string>
#include <vector>

namespace dekf::frontend
{
class RawlogError : public std::runtime_error
{
   public:
    using std::runtime_error::runtime_error;
};

/// Throws RawlogError("where: what"); `where` names file and record ("x.rawlog record 12").
[[noreturn]] inline void throwRawlogError(const std::string& where, const std::string& what)
{
    throw RawlogError(where + ": " + what);
}

class RawlogReader
{
   public:
    /// Largest single allocation while one record is decoded (core::ScopedAllocationLimit):
    /// above it a length field is taken as corrupt. 256 MiB is 40 times a 4K RGB-D frame's
    /// 16-bit depth image.
    static constexpr size_t kMaxAllocationBytes = size_t{256} << 20;
    /// In a plain file, also at most kExpansion times the bytes left (at least 16 MiB): a
    /// corrupt length near the end otherwise makes each attempt zero up to 256 MiB (found by
    /// scripts/fuzz.sh: 31 s on a 20 kB input).
    static constexpr uint64_t kExpansion = 64;
    static constexpr size_t kMinAllocationCapBytes = size_t{16} << 20;
    /// The sum of one record's allocations may be this many times the single cap (1 GiB in a
    /// gz file): a deque sized from a corrupt count grows by small pieces.
    static constexpr size_t kTotalFactor = 4;

    /// Opens `path`; throws RawlogError when it cannot be read.
    explicit RawlogReader(const std::string& path, bool strict = true);
    ~RawlogReader();

    /// The next object, or nullptr at the end of the file. Strict, throws RawlogError naming
    /// the file and record on a truncated or corrupt record; otherwise see the file comment.
    mrpt::serialization::CSerializable::Ptr next();

    /// The bad parts met so far (not strict). Thread-safe: read while another thread reads.
    std::vector<core::InputDamage> damage() const;

    /// 0-based index of the record returned by the last next().
    size_t record() const { return record_ == 0 ? 0 : record_ - 1; }
    /// Number of complete records read so far.
    size_t recordsRead() const { return record_; }
    const std::string& path() const { return path_; }
    /// "file.rawlog record 12" for messages.
    std::string where() const;
    /// Fraction of the compressed file consumed, 0..1 (for progress reports).
    double fractionRead();

   private:
    class ReplayStream;
    /// Reads one object from the replay stream's position; nullptr at a clean end of file.
    /// Throws RawlogError (message without the record's place) on a bad record.
    mrpt::serialization::CSerializable::Ptr readOne();
    /// After a bad record: the next object from which reading succeeds, or nullptr at the end.
    mrpt::serialization::CSerializable::Ptr resynchronise(core::InputDamage& d);
    /// How readOne() at the current place ends, tried in a forked copy of the process first
    /// (resynchronisation candidates only). Unknown: the copy could not try (decode here).
    enum class Trial
    {
        Decodes,
        Fails,
        FailsByCap,  ///< a field or the record's sum is above the allocation cap
        Crashes,     ///< a signal, or no end within kCandidateTimeoutS
        Unknown
    };
    /// `charged`: what the copy's decoding allocated (core::chargedBytes), 0 when unknown.
    Trial tryInChildProcess(uint64_t& charged);
    /// Waits for (wait) or collects (not wait) the copies of tryInChildProcess that gave their
    /// verdict and are exiting.
    void reapChildren(bool wait);
    /// After this many candidates of one bad place that fail by the allocation cap (each
    /// allocates up to kTotalFactor times the cap, about 3 s for 1 GiB in a deque's 512-byte
    /// chunks), the input is taken to end there (found by scripts/fuzz.sh: 55 s on 20 kB).
    static constexpr size_t kMaxCandidatesOverCap = 4;
    static constexpr int kCandidateTimeoutS = 20;
    /// What the candidates of one bad place may allocate in all while they are decoded (in
    /// their copies) before the input is taken to end there: what one record may allocate
    /// (kTotalFactor times kMaxAllocationBytes). Found by scripts/fuzz.sh: 64 candidates of one
    /// place that each failed after allocating within the cap took 11.5 s (0c478e30).
    static constexpr uint64_t kMaxCandidateBytes = uint64_t{kTotalFactor} * kMaxAllocationBytes;
    /// Places that look like a record start tried after one bad record before the input is
    /// taken to end there. A local corruption of a plain file needs one or two; the deflate
    /// output after a flipped gz byte copies real headers into garbage by the thousand.
    static constexpr size_t kMaxCandidates = 64;
    /// The cap on one allocation while the next record is decoded.
    size_t allocationCap() const;
    /// zlib's message when the compressed stream broke ("" when it did not).
    const std::string& gzError() const;
    /// Why the data ended inside a record: truncation or a broken compressed stream.
    std::string endText() const;

    std::string path_;
    bool strict_ = true;
    std::unique_ptr<mrpt::io::CStream> file_;  ///< the file through zlib
    std::unique_ptr<ReplayStream> replay_;
    std::vector<pid_t> children_;  ///< copies of tryInChildProcess not reaped yet
    size_t record_ = 0;
    uint64_t size_ = 0;
    bool ended_ = false;  ///< a bad end was met (not strict): no more records
    /// MRPT read through a null pointer decoding a record (recovered, RawlogReader.cpp).
    bool decoder_faulted_ = false;
    mutable std::mutex damage_mutex_;
    std::vector<core::InputDamage> damage_;
};

}  // namespace dekf::frontend
