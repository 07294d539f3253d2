/* Minimal JSON reader for the host unit test (test vectors only; not firmware).
 * Parses into a caller-provided node pool; strings are not unescaped (the vector
 * file contains no escapes). */
#ifndef JSON_MINI_H
#define JSON_MINI_H

typedef enum { J_NULL, J_BOOL, J_NUM, J_STR, J_ARR, J_OBJ } jtype_t;

typedef struct {
    jtype_t type;
    const char *str; /* J_STR: start of characters (not NUL-terminated) */
    int len;         /* J_STR: length; J_ARR/J_OBJ: child count */
    double num;
    long long inum; /* J_NUM written without fraction/exponent */
    int is_int;
    int boolean;
    const char *key; /* member name when inside an object */
    int klen;
    int first; /* first child index, -1 if none */
    int next;  /* next sibling index, -1 if none */
} jnode_t;

/* Returns the root node index, or -1 on a syntax error / exhausted pool. */
int json_parse(const char *text, jnode_t *pool, int pool_size);
/* Member of object `obj` named key, or -1. */
int json_get(const jnode_t *pool, int obj, const char *key);
/* i-th element of array/object, or -1. */
int json_at(const jnode_t *pool, int arr, int i);
/* 1 if the string node equals s. */
int json_streq(const jnode_t *pool, int node, const char *s);

#endif
