#pragma once
/// \file RawlogReader.h
/// Streams the objects of an MRPT rawlog (gz-compressed or plain) one record at a time, so that
/// an error names the file and the record index, and a truncated file ends with a clear error.

#include <mrpt/io/CFileGZInputStream.h>
#include <mrpt/serialization/CSerializable.h>

#include <memory>
#include <stdexcept>
#include <string>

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
    /// Opens `path`; throws RawlogError when it cannot be read.
    explicit RawlogReader(const std::string& path);
    ~RawlogReader();

    /// The next object, or nullptr at the end of the file. Throws RawlogError naming the file
    /// and record on a truncated or corrupt record.
    mrpt::serialization::CSerializable::Ptr next();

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
    class CountingStream;
    std::string path_;
    std::unique_ptr<mrpt::io::CFileGZInputStream> in_;
    std::unique_ptr<CountingStream> counting_;
    size_t record_ = 0;
    uint64_t size_ = 0;
};

}  // namespace dekf::frontend
