/* The virtual board's EEPROM kept in a file (eeprom_file.h). */
#define _POSIX_C_SOURCE 200809L
#include "eeprom_file.h"

#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/types.h>
#include <unistd.h>

static int fail(eeprom_file* e, const char* what, int err) {
  snprintf(e->error, sizeof e->error, "EEPROM file %s: %s%s%s", e->path, what, err ? ": " : "",
           err ? strerror(err) : "");
  return -1;
}

/* mkdir -p of the folder `path` is in. */
static int make_parent(eeprom_file* e) {
  char dir[EEPROM_FILE_PATH_MAX];
  memcpy(dir, e->path, sizeof dir);
  char* slash = strrchr(dir, '/');
  if (slash == NULL || slash == dir) return 0; /* the working folder, or / */
  *slash = '\0';
  for (char* p = dir + 1;; ++p) {
    const char c = *p;
    if (c != '/' && c != '\0') continue;
    *p = '\0';
    if (mkdir(dir, 0777) != 0 && errno != EEXIST) return fail(e, "cannot create its folder", errno);
    *p = c;
    if (c == '\0') break;
  }
  struct stat st;
  if (stat(dir, &st) != 0 || !S_ISDIR(st.st_mode)) return fail(e, "its folder is not a folder", 0);
  if (access(dir, W_OK | X_OK) != 0) return fail(e, "cannot create the file in its folder", errno);
  return 0;
}

int eeprom_file_open(eeprom_file* e, const char* path, size_t size) {
  e->fd = -1;
  e->error[0] = '\0';
  e->size = size;
  memset(e->bytes, 0xFF, sizeof e->bytes);
  if (path == NULL) path = "";
  if (strlen(path) >= sizeof e->path) {
    snprintf(e->error, sizeof e->error, "EEPROM file path of %zu characters is too long", strlen(path));
    e->path[0] = '\0';
    return -1;
  }
  strcpy(e->path, path);
  if (size == 0 || size > EEPROM_FILE_MAX_BYTES) return fail(e, "unsupported EEPROM size", 0);
  if (e->path[0] == '\0') return 0;
  const int fd = open(e->path, O_RDWR | O_CLOEXEC);
  if (fd < 0) {
    if (errno == ENOENT) return make_parent(e); /* an erased EEPROM, created at the first write */
    return fail(e, "cannot open it for reading and writing", errno);
  }
  struct stat st;
  if (fstat(fd, &st) != 0) {
    const int err = errno;
    close(fd);
    return fail(e, "cannot stat it", err);
  }
  if (!S_ISREG(st.st_mode) || (size_t)st.st_size != size) {
    close(fd);
    char what[96];
    snprintf(what, sizeof what, "%lld bytes, but the EEPROM has %zu (not an image of this board's EEPROM)",
             (long long)st.st_size, size);
    return fail(e, what, 0);
  }
  size_t got = 0;
  while (got < size) {
    const ssize_t n = pread(fd, e->bytes + got, size - got, (off_t)got);
    if (n <= 0) {
      const int err = n < 0 ? errno : 0;
      close(fd);
      return fail(e, "cannot read it", err);
    }
    got += (size_t)n;
  }
  e->fd = fd;
  return 0;
}

static int write_all(int fd, const uint8_t* data, size_t len, size_t offset) {
  while (len > 0) {
    const ssize_t n = pwrite(fd, data, len, (off_t)offset);
    if (n < 0) {
      if (errno == EINTR) continue;
      return -1;
    }
    data += n;
    offset += (size_t)n;
    len -= (size_t)n;
  }
  return 0;
}

int eeprom_file_store(eeprom_file* e, size_t addr, const uint8_t* data, size_t len) {
  if (addr > e->size || len > e->size - addr) return fail(e, "a write past the end of the EEPROM", 0);
  memcpy(e->bytes + addr, data, len);
  if (e->path[0] == '\0') return 0;
  if (e->fd < 0) { /* the first write: the whole image */
    const int fd = open(e->path, O_RDWR | O_CREAT | O_CLOEXEC, 0666);
    if (fd < 0) return fail(e, "cannot create it", errno);
    e->fd = fd;
    if (write_all(fd, e->bytes, e->size, 0) != 0) return fail(e, "cannot write it", errno);
    return 0;
  }
  if (write_all(e->fd, e->bytes + addr, len, addr) != 0) return fail(e, "cannot write it", errno);
  return 0;
}

int eeprom_file_sync(eeprom_file* e, const uint8_t* now) {
  if (memcmp(e->bytes, now, e->size) == 0) return 0;
  size_t i = 0;
  while (i < e->size) {
    if (e->bytes[i] == now[i]) {
      ++i;
      continue;
    }
    size_t end = i + 1;
    while (end < e->size && e->bytes[end] != now[end]) ++end;
    if (eeprom_file_store(e, i, now + i, end - i) != 0) return -1;
    i = end;
  }
  return 1;
}

void eeprom_file_close(eeprom_file* e) {
  if (e->fd >= 0) close(e->fd);
  e->fd = -1;
}
