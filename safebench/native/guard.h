/* MuJoCo errors inside a native call: a return of 1 with the message, not a process exit.
 *
 * mju_error must not return to its caller. MuJoCo calls the thread-local error handler first, so the
 * guarded call installs one that copies the message and longjmps back (the mechanism MuJoCo's own Python
 * bindings use). The previous handler and jump target are restored afterwards, on both exits. Python then
 * raises mujoco.FatalError with the message (safebench/native/__init__.py), as the bindings would have.
 */
#ifndef SAFEBENCH_NATIVE_GUARD_H
#define SAFEBENCH_NATIVE_GUARD_H

#include <setjmp.h>

typedef void (*mj_error_fn)(const char *msg);
typedef mj_error_fn (*get_error_fn)(void);
typedef void (*set_error_fn)(mj_error_fn handler);

extern __thread jmp_buf *native_jmp;
void native_on_error(const char *msg);

/* In a function returning int: run `call`, return 0; on a MuJoCo error return 1 (native_error() says why). */
#define NATIVE_GUARDED(get_error, set_error, call)         \
  do {                                                     \
    jmp_buf native_here_;                                  \
    jmp_buf *volatile native_outer_ = native_jmp;          \
    mj_error_fn volatile native_prev_ = (get_error)();     \
    native_jmp = &native_here_;                            \
    (set_error)(native_on_error);                          \
    if (setjmp(native_here_) == 0) {                       \
      call;                                                \
      (set_error)(native_prev_);                           \
      native_jmp = native_outer_;                          \
      return 0;                                            \
    }                                                      \
    (set_error)(native_prev_);                             \
    native_jmp = native_outer_;                            \
    return 1;                                              \
  } while (0)

#endif
