/* The proxy's data plane in C: relays quiet PostgreSQL sessions on one epoll thread, off the event loop.
 *
 * Why it exists: with every byte passing through Python callbacks, the relay costs more CPU per
 * transaction than PgBouncer, and on a 2-core machine that CPU is taken from the database itself.
 * The measured floor of a bare uvloop relay that inspects nothing is already above PgBouncer's cost,
 * so the bytes of a session that needs no editing must not enter Python at all.
 *
 * The division of labour: Python (postgres/session.py) sets sessions up, authenticates, rewrites and
 * tracks. When a session is at a quiet point with nothing to edit or watch (fast mode, nothing
 * buffered, no rewritten prepared statements), Python pauses its transports and attaches the two
 * sockets here. This thread forwards whole client messages it can prove need no rewrite, with the
 * same lexical filter as Python's hot path (a Query or Parse without "select" and a comma or "join",
 * and without "rlqopt", cannot be a multi-relation SELECT or the session switch), and every server byte, noting
 * what Python's fast mode notes: ReadyForQuery (status, answers owed), ErrorResponse and
 * DEALLOCATE/DISCARD tags. At the first client message it cannot prove harmless (or half a message,
 * EOF, an error, or a request from Python) it stops at that message boundary and hands the session
 * back with every byte it has not forwarded and its scan state, so Python continues exactly where
 * this left off. No Python object is touched while the GIL is released.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <errno.h>
#include <pthread.h>
#include <stdint.h>
#include <string.h>
#include <sys/epoll.h>
#include <sys/eventfd.h>
#include <sys/socket.h>
#include <unistd.h>

enum { R_PYTHON = 0, R_PARTIAL = 1, R_CLOSED = 2, R_DETACHED = 3, N_REASONS = 4 };
enum { SIDE_CLIENT = 0, SIDE_UP = 1 };
#define READ_CHUNK 65536
#define MAX_EVENTS 64

typedef struct {
    char *data;
    size_t len, cap;
} Buf;

static int buf_reserve(Buf *b, size_t extra) {
    if (b->len + extra <= b->cap) return 0;
    size_t cap = b->cap ? b->cap : 4096;
    while (cap < b->len + extra) cap *= 2;
    char *data = realloc(b->data, cap);
    if (data == NULL) return -1;
    b->data = data;
    b->cap = cap;
    return 0;
}

static int buf_append(Buf *b, const char *src, size_t n) {
    if (n == 0) return 0;
    if (buf_reserve(b, n) < 0) return -1;
    memcpy(b->data + b->len, src, n);
    b->len += n;
    return 0;
}

static void buf_consume(Buf *b, size_t n) {
    memmove(b->data, b->data + n, b->len - n);
    b->len -= n;
}

struct Session;
typedef struct {
    struct Session *session;
    int side;
} End;

typedef struct Session {
    long long key;
    int fd[2];
    uint32_t events[2]; /* what each fd is registered for now */
    End ends[2];
    Buf client_in; /* client bytes not yet forwarded: at most the part after a message boundary */
    Buf pending[2]; /* bytes owed to each side that the socket did not take yet */
    Buf scan;       /* server side: an incomplete header, or an incomplete ReadyForQuery/CommandComplete */
    long long skip; /* server side: body bytes of a long message still to pass */
    long long syncs_out;
    int unsynced;
    int status;
    int helpers_gone;
    int reason; /* -1 while relayed here */
    struct Session *next;
} Session;

typedef struct {
    PyObject_HEAD
    int epoll_fd;
    int command_fd; /* Python -> relay thread: attach, detach, stop */
    int notify_fd;  /* relay thread -> Python: sessions handed back */
    Py_ssize_t max_message;
    pthread_mutex_t lock;
    Session *incoming, *done, *active;
    long long *detach_keys;
    size_t detach_len, detach_cap;
    int stop;
    int running;
    int finished;
    /* written by the relay thread only, read by anyone (relaxed atomics) */
    long long queries, server_errors, attached, handed_back[N_REASONS];
} Engine;

static void count(long long *counter, long long n) { __atomic_fetch_add(counter, n, __ATOMIC_RELAXED); }

static uint32_t be32(const char *p) {
    const unsigned char *u = (const unsigned char *)p;
    return ((uint32_t)u[0] << 24) | ((uint32_t)u[1] << 16) | ((uint32_t)u[2] << 8) | (uint32_t)u[3];
}

static int word_at(const char *body, size_t i, size_t n, const char *word, size_t len) {
    if (i + len > n) return 0;
    for (size_t k = 0; k < len; k++)
        if ((body[i + k] | 0x20) != word[k]) return 0;
    return 1;
}

/* The hot path's lexical filter, as in postgres/session.py: a statement may be a candidate only if it holds
 * "select" and a comma or "join" (planning/statement_text.py's is_candidate asks for more), and the session
 * switch holds "rlqopt"; every comparison ignores ASCII case, as the Latin-1 lower() there does for these words. */
static int needs_python(const char *body, size_t n) {
    int select = 0, second = 0;
    for (size_t i = 0; i < n; i++) {
        char l = (char)(body[i] | 0x20);
        if (body[i] == ',') second = 1;
        else if (l == 'j' && word_at(body, i, n, "join", 4)) second = 1;
        else if (l == 's' && word_at(body, i, n, "select", 6)) select = 1;
        else if (l == 'r' && word_at(body, i, n, "rlqopt", 6)) return 1;
    }
    return select && second;
}

static void set_events(Engine *e, Session *s, int side, uint32_t events) {
    if (s->events[side] == events) return;
    struct epoll_event ev = {.events = events, .data.ptr = &s->ends[side]};
    epoll_ctl(e->epoll_fd, EPOLL_CTL_MOD, s->fd[side], &ev);
    s->events[side] = events;
}

/* Read from a side only while nothing read from it earlier is still owed to the other side. */
static void update_interest(Engine *e, Session *s) {
    for (int side = 0; side < 2; side++) {
        uint32_t events = 0;
        if (s->pending[1 - side].len == 0) events |= EPOLLIN;
        if (s->pending[side].len != 0) events |= EPOLLOUT;
        set_events(e, s, side, events);
    }
}

/* Send what is owed to `side`, then `data`; keep what the socket does not take. -1 on a dead socket. */
static int send_to(Session *s, int side, const char *data, size_t n) {
    Buf *owed = &s->pending[side];
    if (owed->len) {
        ssize_t sent = send(s->fd[side], owed->data, owed->len, MSG_NOSIGNAL);
        if (sent < 0 && errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR) return -1;
        if (sent > 0) buf_consume(owed, (size_t)sent);
        if (owed->len) return buf_append(owed, data, n);
    }
    size_t off = 0;
    while (off < n) {
        ssize_t sent = send(s->fd[side], data + off, n - off, MSG_NOSIGNAL);
        if (sent < 0) {
            if (errno == EINTR) continue;
            if (errno == EAGAIN || errno == EWOULDBLOCK) break;
            return -1;
        }
        off += (size_t)sent;
    }
    return buf_append(owed, data + off, n - off);
}

/* Walk complete client messages from the buffer's start; forward the harmless prefix. */
static void on_client_bytes(Engine *e, Session *s) {
    Buf *in = &s->client_in;
    size_t pos = 0;
    int stop = -1;
    long long queries = 0, syncs_before = s->syncs_out;
    int unsynced_before = s->unsynced;
    while (in->len - pos >= 5) {
        char kind = in->data[pos];
        uint32_t length = be32(in->data + pos + 1);
        if (length < 4 || (Py_ssize_t)length > e->max_message) {
            stop = R_PYTHON; /* Python words the protocol error */
            break;
        }
        size_t end = pos + 1 + length;
        if (end > in->len) break;
        const char *body = in->data + pos + 5;
        size_t body_len = length - 4;
        switch (kind) {
        case 'Q':
            if (body_len == 0 || body[body_len - 1] != 0 || needs_python(body, body_len)) stop = R_PYTHON;
            else queries++, s->syncs_out++;
            break;
        case 'P':
            if (needs_python(body, body_len)) stop = R_PYTHON;
            else s->unsynced = 1;
            break;
        case 'E':
            queries++, s->unsynced = 1;
            break;
        case 'B': case 'D': case 'C':
            s->unsynced = 1;
            break;
        case 'S':
            s->syncs_out++, s->unsynced = 0;
            break;
        case 'F':
            s->syncs_out++; /* a FunctionCall is answered up to ReadyForQuery, like a Query */
            break;
        case 'H':
            break;
        default: /* Terminate, COPY data, anything unknown: Python's */
            stop = R_PYTHON;
        }
        if (stop >= 0) break;
        pos = end;
    }
    if (pos && send_to(s, SIDE_UP, in->data, pos) < 0) {
        /* nothing went through: Python gets these messages back and counts them itself */
        s->syncs_out = syncs_before, s->unsynced = unsynced_before;
        s->reason = R_CLOSED;
        return;
    }
    if (queries) count(&e->queries, queries);
    buf_consume(in, pos);
    if (stop >= 0) s->reason = stop;
    else if (in->len) s->reason = R_PARTIAL; /* Python times out a stalled half message, and bounds its size */
}

/* Python's fast-mode scan (`_scan_fast`/`_scan_split`) over bytes already sent on to the client. */
static void scan_walk(Engine *e, Session *s, const char *buf, size_t start, size_t n, size_t *stopped) {
    size_t pos = start;
    while (n - pos >= 5) {
        char kind = buf[pos];
        uint32_t length = be32(buf + pos + 1);
        if (length < 4) length = 4; /* malformed (PostgreSQL never sends it): step over the header, read nothing */
        size_t end = pos + 1 + (size_t)length;
        if (kind == 'Z' || kind == 'C') {
            if (end > n) break;
            if (kind == 'Z') {
                if (length >= 5) s->status = (unsigned char)buf[pos + 5];
                if (s->syncs_out) s->syncs_out--;
            } else {
                const char *tag = buf + pos + 5;
                size_t tag_len = length - 4;
                if ((tag_len >= 10 && memcmp(tag, "DEALLOCATE", 10) == 0) ||
                    (tag_len >= 7 && memcmp(tag, "DISCARD", 7) == 0))
                    s->helpers_gone = 1;
            }
        } else if (kind == 'E') {
            count(&e->server_errors, 1);
        }
        if (end > n) { /* a long message: pass over its body without buffering it */
            s->skip = (long long)(end - n);
            pos = n;
            break;
        }
        pos = end;
    }
    *stopped = pos;
}

static void scan_server_bytes(Engine *e, Session *s, const char *data, size_t n) {
    size_t start = 0, stopped;
    if (s->skip) {
        if ((size_t)s->skip >= n) {
            s->skip -= (long long)n;
            return;
        }
        start = (size_t)s->skip;
        s->skip = 0;
    }
    if (s->scan.len) { /* a header or a short message was split across reads: join it with what follows */
        if (buf_append(&s->scan, data + start, n - start) < 0) {
            s->reason = R_CLOSED;
            return;
        }
        scan_walk(e, s, s->scan.data, 0, s->scan.len, &stopped);
        buf_consume(&s->scan, stopped);
        return;
    }
    scan_walk(e, s, data, start, n, &stopped);
    if (stopped < n && buf_append(&s->scan, data + stopped, n - stopped) < 0) s->reason = R_CLOSED;
}

static void on_readable(Engine *e, Session *s, int side, char *chunk) {
    ssize_t got = recv(s->fd[side], chunk, READ_CHUNK, 0);
    if (got < 0) {
        if (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) return;
        s->reason = R_CLOSED; /* Python's transport meets the same error when it reads again */
        return;
    }
    if (got == 0) {
        s->reason = R_CLOSED; /* EOF stays readable: Python's transport sees it on resume */
        return;
    }
    if (side == SIDE_CLIENT) {
        if (buf_append(&s->client_in, chunk, (size_t)got) < 0) {
            s->reason = R_CLOSED;
            return;
        }
        on_client_bytes(e, s);
    } else {
        if (send_to(s, SIDE_CLIENT, chunk, (size_t)got) < 0) {
            s->reason = R_CLOSED;
            return;
        }
        scan_server_bytes(e, s, chunk, (size_t)got);
    }
}

static void session_free(Session *s) {
    free(s->client_in.data);
    free(s->pending[0].data);
    free(s->pending[1].data);
    free(s->scan.data);
    free(s);
}

/* Take the command queue: new sessions start being relayed, detach requests end theirs. */
static void take_commands(Engine *e) {
    uint64_t ignored;
    if (read(e->command_fd, &ignored, sizeof ignored) < 0 && errno != EAGAIN) return;
    pthread_mutex_lock(&e->lock);
    Session *incoming = e->incoming;
    e->incoming = NULL;
    size_t n_keys = e->detach_len;
    long long *keys = NULL;
    if (n_keys) {
        keys = malloc(n_keys * sizeof *keys);
        if (keys) memcpy(keys, e->detach_keys, n_keys * sizeof *keys);
        e->detach_len = 0;
    }
    pthread_mutex_unlock(&e->lock);
    while (incoming) {
        Session *s = incoming;
        incoming = s->next;
        int ok = 1;
        for (int side = 0; side < 2; side++) {
            struct epoll_event ev = {.events = EPOLLIN, .data.ptr = &s->ends[side]};
            if (epoll_ctl(e->epoll_fd, EPOLL_CTL_ADD, s->fd[side], &ev) < 0) ok = 0;
            s->events[side] = EPOLLIN;
        }
        s->next = e->active;
        e->active = s;
        if (!ok) s->reason = R_CLOSED;
        count(&e->attached, 1);
    }
    for (size_t i = 0; keys && i < n_keys; i++)
        for (Session *s = e->active; s; s = s->next)
            if (s->key == keys[i] && s->reason < 0) s->reason = R_DETACHED;
    free(keys);
}

/* Hand every session that stopped back to Python, in one wake-up of its event loop. */
static void hand_back(Engine *e) {
    Session *ready = NULL;
    Session **p = &e->active;
    while (*p) {
        Session *s = *p;
        if (s->reason < 0) {
            p = &s->next;
            continue;
        }
        *p = s->next;
        for (int side = 0; side < 2; side++) epoll_ctl(e->epoll_fd, EPOLL_CTL_DEL, s->fd[side], NULL);
        count(&e->handed_back[s->reason], 1);
        s->next = ready;
        ready = s;
    }
    if (!ready) return;
    pthread_mutex_lock(&e->lock);
    Session *last = ready;
    while (last->next) last = last->next;
    last->next = e->done;
    e->done = ready;
    pthread_mutex_unlock(&e->lock);
    uint64_t one = 1;
    if (write(e->notify_fd, &one, sizeof one) < 0) { /* the counter cannot overflow in practice */
    }
}

/* Relay until stop() or a failure (its errno), then hand every session back, attached or still incoming. */
static int relay_loop(Engine *e) {
    struct epoll_event events[MAX_EVENTS];
    char *chunk = malloc(READ_CHUNK);
    int failure = chunk == NULL ? ENOMEM : 0;
    while (!failure) {
        int n = epoll_wait(e->epoll_fd, events, MAX_EVENTS, -1);
        if (n < 0) {
            if (errno != EINTR) failure = errno;
            continue;
        }
        int commands = 0;
        for (int i = 0; i < n; i++) {
            End *end = events[i].data.ptr;
            if (end == NULL) {
                commands = 1;
                continue;
            }
            Session *s = end->session;
            if (s->reason >= 0) continue;
            uint32_t ev = events[i].events;
            if (ev & EPOLLOUT) {
                if (send_to(s, end->side, NULL, 0) < 0) s->reason = R_CLOSED;
            }
            if (s->reason < 0 && (ev & (EPOLLIN | EPOLLHUP | EPOLLERR)) && (s->events[end->side] & EPOLLIN))
                on_readable(e, s, end->side, chunk);
            if (s->reason < 0 && (ev & (EPOLLHUP | EPOLLERR)) && !(s->events[end->side] & EPOLLIN))
                s->reason = R_CLOSED;
            if (s->reason < 0) update_interest(e, s);
        }
        if (commands) take_commands(e);
        hand_back(e);
        pthread_mutex_lock(&e->lock);
        int stop = e->stop;
        pthread_mutex_unlock(&e->lock);
        if (stop) break;
    }
    pthread_mutex_lock(&e->lock);
    e->finished = 1; /* attach() refuses from now on */
    pthread_mutex_unlock(&e->lock);
    take_commands(e);
    for (Session *s = e->active; s; s = s->next)
        if (s->reason < 0) s->reason = R_DETACHED;
    hand_back(e);
    free(chunk);
    return failure;
}

/* -- Python interface ------------------------------------------------------------------------------ */

static void wake(int fd) {
    uint64_t one = 1;
    if (write(fd, &one, sizeof one) < 0) { /* eventfd: cannot overflow in practice */
    }
}

static int Engine_init(Engine *self, PyObject *args, PyObject *kwds) {
    static char *kwlist[] = {"max_message_bytes", NULL};
    Py_ssize_t max_message;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "n", kwlist, &max_message)) return -1;
    if (self->epoll_fd > 0) {
        PyErr_SetString(PyExc_RuntimeError, "the relay engine is already initialised");
        return -1;
    }
    self->max_message = max_message;
    self->epoll_fd = epoll_create1(EPOLL_CLOEXEC);
    self->command_fd = eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
    self->notify_fd = eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
    if (self->epoll_fd < 0 || self->command_fd < 0 || self->notify_fd < 0) {
        PyErr_SetFromErrno(PyExc_OSError);
        return -1;
    }
    struct epoll_event ev = {.events = EPOLLIN, .data.ptr = NULL};
    if (epoll_ctl(self->epoll_fd, EPOLL_CTL_ADD, self->command_fd, &ev) < 0) {
        PyErr_SetFromErrno(PyExc_OSError);
        return -1;
    }
    pthread_mutex_init(&self->lock, NULL);
    return 0;
}

static void Engine_dealloc(Engine *self) {
    for (Session *lists[3] = {self->incoming, self->done, self->active}, **l = lists; l < lists + 3; l++)
        for (Session *s = *l, *next; s; s = next) next = s->next, session_free(s);
    free(self->detach_keys);
    if (self->epoll_fd > 0) close(self->epoll_fd);
    if (self->command_fd > 0) close(self->command_fd);
    if (self->notify_fd > 0) close(self->notify_fd);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static PyObject *Engine_run(Engine *self, PyObject *Py_UNUSED(ignored)) {
    pthread_mutex_lock(&self->lock);
    int already = self->running;
    self->running = 1;
    pthread_mutex_unlock(&self->lock);
    if (already) {
        PyErr_SetString(PyExc_RuntimeError, "the relay engine is already running");
        return NULL;
    }
    int failure;
    Py_BEGIN_ALLOW_THREADS
    failure = relay_loop(self);
    Py_END_ALLOW_THREADS
    if (failure) {
        errno = failure;
        return PyErr_SetFromErrno(PyExc_OSError);
    }
    Py_RETURN_NONE;
}

static PyObject *Engine_attach(Engine *self, PyObject *args) {
    long long key, syncs_out;
    int client_fd, up_fd, unsynced, status;
    if (!PyArg_ParseTuple(args, "LiiLpC", &key, &client_fd, &up_fd, &syncs_out, &unsynced, &status)) return NULL;
    Session *s = calloc(1, sizeof *s);
    if (s == NULL) return PyErr_NoMemory();
    s->key = key;
    s->fd[SIDE_CLIENT] = client_fd;
    s->fd[SIDE_UP] = up_fd;
    s->ends[0] = (End){s, SIDE_CLIENT};
    s->ends[1] = (End){s, SIDE_UP};
    s->syncs_out = syncs_out;
    s->unsynced = unsynced;
    s->status = status;
    s->reason = -1;
    pthread_mutex_lock(&self->lock);
    int closed = self->stop || self->finished;
    if (!closed) {
        s->next = self->incoming;
        self->incoming = s;
    }
    pthread_mutex_unlock(&self->lock);
    if (closed) {
        free(s);
        PyErr_SetString(PyExc_RuntimeError, "the relay engine has stopped");
        return NULL;
    }
    wake(self->command_fd);
    Py_RETURN_NONE;
}

static PyObject *Engine_detach(Engine *self, PyObject *args) {
    long long key;
    if (!PyArg_ParseTuple(args, "L", &key)) return NULL;
    pthread_mutex_lock(&self->lock);
    if (self->detach_len == self->detach_cap) {
        size_t cap = self->detach_cap ? 2 * self->detach_cap : 16;
        long long *keys = realloc(self->detach_keys, cap * sizeof *keys);
        if (keys == NULL) {
            pthread_mutex_unlock(&self->lock);
            return PyErr_NoMemory();
        }
        self->detach_keys = keys;
        self->detach_cap = cap;
    }
    self->detach_keys[self->detach_len++] = key;
    pthread_mutex_unlock(&self->lock);
    wake(self->command_fd);
    Py_RETURN_NONE;
}

static PyObject *bytes_of(const Buf *b) { return PyBytes_FromStringAndSize(b->len ? b->data : "", (Py_ssize_t)b->len); }

static PyObject *Engine_collect(Engine *self, PyObject *Py_UNUSED(ignored)) {
    uint64_t ignored;
    if (read(self->notify_fd, &ignored, sizeof ignored) < 0 && errno != EAGAIN) return PyErr_SetFromErrno(PyExc_OSError);
    pthread_mutex_lock(&self->lock);
    Session *done = self->done;
    self->done = NULL;
    pthread_mutex_unlock(&self->lock);
    PyObject *out = PyList_New(0);
    for (Session *s = done, *next; s; s = next) {
        next = s->next;
        if (out != NULL) {
            PyObject *item = Py_BuildValue(
                "(LiNNNNLLNCN)", s->key, s->reason, bytes_of(&s->client_in), bytes_of(&s->pending[SIDE_UP]),
                bytes_of(&s->pending[SIDE_CLIENT]), bytes_of(&s->scan), s->skip, s->syncs_out,
                PyBool_FromLong(s->unsynced), s->status, PyBool_FromLong(s->helpers_gone));
            if (item == NULL || PyList_Append(out, item) < 0) Py_CLEAR(out);
            Py_XDECREF(item);
        }
        session_free(s);
    }
    return out;
}

static PyObject *Engine_stop(Engine *self, PyObject *Py_UNUSED(ignored)) {
    pthread_mutex_lock(&self->lock);
    self->stop = 1;
    pthread_mutex_unlock(&self->lock);
    wake(self->command_fd);
    Py_RETURN_NONE;
}

static PyObject *Engine_fileno(Engine *self, PyObject *Py_UNUSED(ignored)) { return PyLong_FromLong(self->notify_fd); }

static PyObject *Engine_counters(Engine *self, PyObject *Py_UNUSED(ignored)) {
    long long r[N_REASONS];
    for (int i = 0; i < N_REASONS; i++) r[i] = __atomic_load_n(&self->handed_back[i], __ATOMIC_RELAXED);
    return Py_BuildValue("{sLsLsLs{sLsLsLsL}}", "queries", __atomic_load_n(&self->queries, __ATOMIC_RELAXED),
                         "server_errors", __atomic_load_n(&self->server_errors, __ATOMIC_RELAXED), "attached",
                         __atomic_load_n(&self->attached, __ATOMIC_RELAXED), "handed_back", "python", r[R_PYTHON],
                         "partial", r[R_PARTIAL], "closed", r[R_CLOSED], "detached", r[R_DETACHED]);
}

static PyMethodDef Engine_methods[] = {
    {"run", (PyCFunction)Engine_run, METH_NOARGS, "Relay attached sessions until stop(); call on its own thread."},
    {"attach", (PyCFunction)Engine_attach, METH_VARARGS,
     "attach(key, client_fd, upstream_fd, syncs_out, unsynced, status): relay a quiet session here."},
    {"detach", (PyCFunction)Engine_detach, METH_VARARGS, "detach(key): hand that session back soon."},
    {"collect", (PyCFunction)Engine_collect, METH_NOARGS,
     "Sessions handed back: (key, reason, client_bytes, to_upstream, to_client, scan, skip, syncs_out, unsynced, "
     "status, helpers_gone)."},
    {"stop", (PyCFunction)Engine_stop, METH_NOARGS, "End run() after handing every session back."},
    {"fileno", (PyCFunction)Engine_fileno, METH_NOARGS, "Readable when collect() has sessions to return."},
    {"counters", (PyCFunction)Engine_counters, METH_NOARGS, "Live counters of the relayed traffic."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject EngineType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "server.proxy._relay.Engine",
    .tp_basicsize = sizeof(Engine),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Engine_init,
    .tp_dealloc = (destructor)Engine_dealloc,
    .tp_methods = Engine_methods,
    .tp_doc = "The C relay for quiet PostgreSQL sessions (see server/proxy/offload.py).",
};

static struct PyModuleDef relay_module = {
    PyModuleDef_HEAD_INIT, "_relay", "The proxy's data plane for sessions that need no editing.", -1, NULL, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__relay(void) {
    if (PyType_Ready(&EngineType) < 0) return NULL;
    PyObject *m = PyModule_Create(&relay_module);
    if (m == NULL) return NULL;
    Py_INCREF(&EngineType);
    if (PyModule_AddObject(m, "Engine", (PyObject *)&EngineType) < 0) {
        Py_DECREF(&EngineType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
