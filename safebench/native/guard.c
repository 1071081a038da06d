/* The handler and message of guard.h. */
#include <string.h>

#include "guard.h"

__thread jmp_buf *native_jmp;
static __thread char native_message[2048];

void native_on_error(const char *msg) {
  strncpy(native_message, msg ? msg : "", sizeof native_message - 1);
  native_message[sizeof native_message - 1] = '\0';
  longjmp(*native_jmp, 1);
}

/* The message of the last MuJoCo error a guarded call returned 1 for, on this thread. */
const char *native_error(void) { return native_message; }
