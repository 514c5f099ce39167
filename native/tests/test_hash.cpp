#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "kagemusha/util/hash.h"

using namespace kagemusha;

TEST(Sha256, MatchesPublishedTestVectors) {
  EXPECT_EQ(sha256_bytes(""), "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
  EXPECT_EQ(sha256_bytes("abc"), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
  EXPECT_EQ(sha256_bytes("abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq"),
            "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1");
}

TEST(Sha256, FileDigestEqualsByteDigestAcrossBlockBoundaries) {
  const auto path = std::filesystem::temp_directory_path() / "kagemusha_hash_test.bin";
  std::string bytes;
  for (int i = 0; i < (1 << 20) + 77; ++i) bytes += static_cast<char>(i * 31 % 251);
  std::ofstream(path, std::ios::binary) << bytes;
  EXPECT_EQ(sha256_file(path), sha256_bytes(bytes));
  std::filesystem::remove(path);
}
